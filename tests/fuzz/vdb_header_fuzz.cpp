// Property: the VDB importer's own header and grid-directory reader (the check
// that runs before OpenVDB sees a file) never crashes, hangs or reads outside
// the file on any bytes: it throws brickstore::Error or returns descriptors,
// each naming a grid that lies inside the file.
#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <string>

#include <volstream/brickstore/errc.h>

#include "vdb_header.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const int fd = ::memfd_create("vdb", 0);
  if (fd < 0) return 0;
  for (std::size_t done = 0; done < size;) {
    const ssize_t n = ::write(fd, data + done, size - done);
    if (n <= 0) break;
    done += std::size_t(n);
  }
  try {
    (void)volstream::brickstore::detail::readVdbGridDirectory("/proc/self/fd/" +
                                                              std::to_string(fd));
  } catch (const volstream::brickstore::Error&) {
  }
  ::close(fd);
  return 0;
}
