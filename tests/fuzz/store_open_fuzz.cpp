// Property: Store::open on arbitrary bytes never crashes, never reads out of
// bounds and never allocates more than the file's size implies; it either
// throws brickstore::Error or returns a store whose every brick can be read
// (each readBrick returns a value or an error code, never crashes).
#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
  const int fd = ::memfd_create("store", 0);
  if (fd < 0) return 0;
  for (std::size_t done = 0; done < size;) {
    const ssize_t n = ::write(fd, data + done, size - done);
    if (n <= 0) break;
    done += std::size_t(n);
  }
  const std::string path = "/proc/self/fd/" + std::to_string(fd);
  try {
    auto store = volstream::brickstore::Store::open(path);
    std::vector<std::byte> out(store->brickShape().byteSize());
    const auto& layout = store->layout();
    for (std::uint64_t n = 0; n < layout.totalBricks() && n < 4096; ++n)
      (void)store->readBrick(layout.keyAt(n), codecs, out);
  } catch (const volstream::brickstore::Error&) {
  }
  ::close(fd);
  return 0;
}
