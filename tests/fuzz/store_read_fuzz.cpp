// Property: for any bytes that Store::open accepts, reading the whole store —
// every brick through readBrick (with its error context: the brick's key, or
// a neighbour's where the store rebuilds aprons), verifyStore, the
// coarsest level through readRegion and every brick through a BrickCache —
// never crashes, reads out of bounds or leaks: each read yields the brick or
// an error; a region read either completes or throws brickstore::Error. Run
// with checksums ignored (FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION), so the
// codecs see the mutated payloads.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/store_access.h>
#include <volstream/codec/check.h>
#include <volstream/codec/codec.h>

#include "memory_source.h"

namespace bs = volstream::brickstore;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  std::shared_ptr<const bs::Store> store;
  try {
    store = bs::Store::open(std::make_shared<volstream::fuzz::MemorySource>(data, size), codecs);
  } catch (const bs::Error&) {
    return 0;
  }
  const bs::OctreeLayout& layout = store->layout();
  // A store that opened has an index entry for each brick inside its bytes:
  // reading all of them is bounded by the input size.
  const std::uint64_t total = layout.totalBricks();
  std::vector<std::byte> out(store->brickShape().byteSize());
  for (std::uint64_t n = 0; n < total; ++n) {
    bs::BrickReadError why;
    const bs::BrickKey key = layout.keyAt(n);
    if (const std::error_code ec = store->readBrick(key, codecs, out, &why)) {
      VS_CHECK(why.code == ec);
      // The brick itself, or with rebuilt aprons a neighbour whose interior
      // its apron needs.
      auto near = [](std::uint32_t a, std::uint32_t b) { return a + 1 >= b && b + 1 >= a; };
      VS_CHECK(why.key == key || (store->header().apronCoding == bs::ApronCoding::kRebuilt &&
                                  why.key.level == key.level && near(why.key.i, key.i) &&
                                  near(why.key.j, key.j) && near(why.key.k, key.k)));
      (void)why.toString();
    }
  }
  (void)bs::verifyStore(*store, codecs);
  const int top = layout.levelCount() - 1;
  const bs::Dims& d = layout.levelDims(top);
  try {
    bs::readRegion(*store, codecs, top, bs::VoxelBox{{0, 0, 0}, {d.x, d.y, d.z}},
                   [](std::uint64_t, std::uint64_t, std::span<const std::byte>) {});
  } catch (const bs::Error&) {
  }
  bs::BrickCache cache(store, codecs, 4 * out.size(), 0);
  for (std::uint64_t n = 0; n < total && n < 64; ++n) (void)cache.acquire(layout.keyAt(n));
  return 0;
}
