// Property: Store::open on arbitrary bytes never crashes, never reads out of
// bounds and never allocates more than the file's size implies; it either
// throws brickstore::Error or returns a store whose every brick can be read
// (each readBrick returns a value or an error code, never crashes).
//
// In fuzzing builds (FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION, set by
// CMakeLists.txt) checksum mismatches are ignored, so mutated inputs reach the
// level table, the index entries and the payload decoders.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>

#include "memory_source.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  try {
    auto store = volstream::brickstore::Store::open(
        std::make_shared<volstream::fuzz::MemorySource>(data, size), codecs);
    std::vector<std::byte> out(store->brickShape().byteSize());
    const auto& layout = store->layout();
    for (std::uint64_t n = 0; n < layout.totalBricks() && n < 4096; ++n)
      (void)store->readBrick(layout.keyAt(n), codecs, out);
  } catch (const volstream::brickstore::Error&) {
  }
  return 0;
}
