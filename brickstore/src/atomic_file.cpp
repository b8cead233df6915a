#include <volstream/brickstore/atomic_file.h>

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <filesystem>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

#include "file_io.h"

namespace volstream::brickstore {
namespace {

std::atomic<unsigned> gTempCounter{0};

void writeAll(int fd, const std::string& path, std::uint64_t offset,
              std::span<const std::byte> bytes) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::pwrite(fd, bytes.data() + done, bytes.size() - done, off_t(offset + done));
    if (n < 0) {
      if (errno == EINTR) continue;
      throw Error(Errc::kIo, fmt::format("{}: write failed at byte {}: {}", path, offset + done,
                                         detail::errnoMessage()));
    }
    done += std::size_t(n);
  }
}

}  // namespace

AtomicFileWriter::AtomicFileWriter(const std::string& path) : path_(path) {
  const std::filesystem::path p(path);
  const std::filesystem::path dir = p.has_parent_path() ? p.parent_path() : ".";
  tempPath_ = (dir / fmt::format(".{}.tmp-{}-{}", p.filename().string(), ::getpid(),
                                 gTempCounter.fetch_add(1)))
                  .string();
  fd_ = ::open(tempPath_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd_ < 0)
    throw Error(Errc::kIo,
                fmt::format("{}: cannot create output: {}", path, detail::errnoMessage()));
}

AtomicFileWriter::~AtomicFileWriter() {
  if (fd_ >= 0) ::close(fd_);
  if (!committed_) ::unlink(tempPath_.c_str());
}

void AtomicFileWriter::write(std::span<const std::byte> bytes) {
  writeAll(fd_, path_, size_, bytes);
  size_ += bytes.size();
}

void AtomicFileWriter::writeAt(std::uint64_t offset, std::span<const std::byte> bytes) {
  writeAll(fd_, path_, offset, bytes);
  if (offset + bytes.size() > size_) size_ = offset + bytes.size();
}

void AtomicFileWriter::commit() {
  if (committed_) return;
  if (::fsync(fd_) != 0)
    throw Error(Errc::kIo, fmt::format("{}: fsync failed: {}", path_, detail::errnoMessage()));
  if (::close(fd_) != 0) {
    fd_ = -1;
    throw Error(Errc::kIo, fmt::format("{}: close failed: {}", path_, detail::errnoMessage()));
  }
  fd_ = -1;
  if (::rename(tempPath_.c_str(), path_.c_str()) != 0)
    throw Error(Errc::kIo, fmt::format("{}: cannot rename {} into place: {}", path_, tempPath_,
                                       detail::errnoMessage()));
  committed_ = true;
  // Make the rename itself durable.
  const std::filesystem::path p(path_);
  const std::string dir = p.has_parent_path() ? p.parent_path().string() : ".";
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

}  // namespace volstream::brickstore
