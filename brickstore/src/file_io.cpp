#include "file_io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include <fmt/format.h>

namespace volstream::brickstore::detail {

std::string errnoMessage() { return std::strerror(errno); }

ReadFile::ReadFile(const std::string& path) : path_(path) {
  fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd_ < 0) throw Error(Errc::kIo, fmt::format("{}: cannot open: {}", path, errnoMessage()));
  struct stat st {};
  if (::fstat(fd_, &st) != 0) {
    const std::string why = errnoMessage();
    ::close(fd_);
    throw Error(Errc::kIo, fmt::format("{}: cannot stat: {}", path, why));
  }
  if (S_ISDIR(st.st_mode)) {
    ::close(fd_);
    throw Error(Errc::kIo, fmt::format("{}: is a directory, not a file", path));
  }
  size_ = std::uint64_t(st.st_size);
}

ReadFile::~ReadFile() {
  if (fd_ >= 0) ::close(fd_);
}

void ReadFile::readAt(std::uint64_t offset, std::span<std::byte> out) const {
  std::size_t done = 0;
  while (done < out.size()) {
    const ssize_t n = ::pread(fd_, out.data() + done, out.size() - done, off_t(offset + done));
    if (n < 0) {
      if (errno == EINTR) continue;
      throw Error(Errc::kIo,
                  fmt::format("{}: read failed at byte {}: {}", path_, offset + done, errnoMessage()));
    }
    if (n == 0)
      throw Error(Errc::kTruncated,
                  fmt::format("{}: file ends at byte {}, expected {} more bytes", path_,
                              offset + done, out.size() - done));
    done += std::size_t(n);
  }
}

void byteSwapInPlace(std::span<std::byte> data, std::size_t width) {
  if (width <= 1) return;
  for (std::size_t i = 0; i + width <= data.size(); i += width)
    std::reverse(data.begin() + std::ptrdiff_t(i), data.begin() + std::ptrdiff_t(i + width));
}

}  // namespace volstream::brickstore::detail
