// Private file helpers for importers and the store: descriptors with errno-
// carrying errors, positional reads, byte-order conversion.
#pragma once

#include <bit>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore::detail {

/// A read-only file opened with open(2); pread is thread-safe on one instance.
class ReadFile {
 public:
  /// Throws Error(kIo) "PATH: cannot open: <strerror>".
  explicit ReadFile(const std::string& path);
  ~ReadFile();
  ReadFile(const ReadFile&) = delete;
  ReadFile& operator=(const ReadFile&) = delete;

  const std::string& path() const { return path_; }
  std::uint64_t size() const { return size_; }
  /// Reads exactly out.size() bytes at `offset`; throws kTruncated if the file
  /// ends first, kIo on a read error.
  void readAt(std::uint64_t offset, std::span<std::byte> out) const;

 private:
  std::string path_;
  int fd_ = -1;
  std::uint64_t size_ = 0;
};

/// Reverses the bytes of each `width`-byte element in place (width 1 is a no-op).
void byteSwapInPlace(std::span<std::byte> data, std::size_t width);

inline bool hostIsLittleEndian() { return std::endian::native == std::endian::little; }

/// "strerror(errno)" of the current errno.
std::string errnoMessage();

}  // namespace volstream::brickstore::detail
