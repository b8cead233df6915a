#include "file_io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include <filesystem>
#include <memory>

#include <fmt/format.h>

#include <volstream/brickstore/byte_source.h>

namespace volstream::brickstore {
namespace {

std::error_code lastError() {
  return {errno, std::system_category()};
}

// The default ByteSource: one descriptor, pread. size() and identity() come
// from fstat of that descriptor, so they describe the bytes actually read even
// if the path is replaced afterwards.
class FileSource final : public ByteSource {
 public:
  explicit FileSource(const std::string& path) : name_(path) {
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0)
      throw Error(Errc::kIo, fmt::format("{}: cannot open: {}", path, detail::errnoMessage()));
    struct stat st {};
    if (::fstat(fd_, &st) != 0) {
      const std::string why = detail::errnoMessage();
      ::close(fd_);
      throw Error(Errc::kIo, fmt::format("{}: cannot stat: {}", path, why));
    }
    if (S_ISDIR(st.st_mode)) {
      ::close(fd_);
      throw Error(Errc::kIo, fmt::format("{}: cannot open: is a directory, not a file", path));
    }
    size_ = std::uint64_t(st.st_size);
    identity_ =
        fmt::format("{}:{}:{}:{}", std::uint64_t(st.st_dev), std::uint64_t(st.st_ino), size_,
                    std::int64_t(st.st_mtim.tv_sec) * 1'000'000'000 + st.st_mtim.tv_nsec);
  }
  ~FileSource() override { ::close(fd_); }
  FileSource(const FileSource&) = delete;
  FileSource& operator=(const FileSource&) = delete;

  const std::string& name() const override { return name_; }
  std::uint64_t size() const override { return size_; }
  std::string identity() const override { return identity_; }
  IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    for (;;) {
      const ssize_t n = ::pread(fd_, out.data(), out.size(), off_t(offset));
      if (n >= 0) return {std::size_t(n), {}};
      if (errno != EINTR) return {0, lastError()};
    }
  }

 private:
  std::string name_, identity_;
  int fd_ = -1;
  std::uint64_t size_ = 0;
};

class LocalWritableFile final : public WritableFile {
 public:
  explicit LocalWritableFile(int fd) : fd_(fd) {}
  ~LocalWritableFile() override {
    if (fd_ >= 0) ::close(fd_);
  }
  LocalWritableFile(const LocalWritableFile&) = delete;
  LocalWritableFile& operator=(const LocalWritableFile&) = delete;

  IoResult writeSome(std::uint64_t offset, std::span<const std::byte> bytes) override {
    for (;;) {
      const ssize_t n = ::pwrite(fd_, bytes.data(), bytes.size(), off_t(offset));
      if (n >= 0) return {std::size_t(n), {}};
      if (errno != EINTR) return {0, lastError()};
    }
  }
  std::error_code sync() override { return ::fsync(fd_) == 0 ? std::error_code{} : lastError(); }
  std::error_code close() override {
    const int fd = fd_;
    fd_ = -1;
    return ::close(fd) == 0 ? std::error_code{} : lastError();
  }

 private:
  int fd_ = -1;
};

class LocalFileSystem final : public FileSystem {
 public:
  std::unique_ptr<WritableFile> create(const std::string& path, std::error_code& ec) override {
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) {
      ec = lastError();
      return nullptr;
    }
    ec.clear();
    return std::make_unique<LocalWritableFile>(fd);
  }
  std::shared_ptr<const ByteSource> openRead(const std::string& path) override {
    return openFileSource(path);
  }
  std::error_code rename(const std::string& from, const std::string& to) override {
    return ::rename(from.c_str(), to.c_str()) == 0 ? std::error_code{} : lastError();
  }
  std::error_code remove(const std::string& path) override {
    return ::unlink(path.c_str()) == 0 ? std::error_code{} : lastError();
  }
  std::error_code syncDirectory(const std::string& dir) override {
    const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (fd < 0) return lastError();
    const std::error_code ec = ::fsync(fd) == 0 ? std::error_code{} : lastError();
    ::close(fd);
    return ec;
  }
};

}  // namespace

std::error_code readFully(const ByteSource& source, std::uint64_t offset, std::span<std::byte> out,
                          std::uint64_t* stoppedAt) {
  std::size_t done = 0;
  while (done < out.size()) {
    const IoResult r = source.readSome(offset + done, out.subspan(done));
    done += std::min(r.bytes, out.size() - done);
    if (r.error) {
      if (r.error == std::errc::interrupted) continue;
      if (stoppedAt) *stoppedAt = offset + done;
      return r.error;
    }
    if (r.bytes == 0) {
      if (stoppedAt) *stoppedAt = offset + done;
      return Errc::kTruncated;
    }
  }
  return {};
}

std::shared_ptr<const ByteSource> openFileSource(const std::string& path) {
  return std::make_shared<FileSource>(path);
}

FileSystem& localFileSystem() {
  static LocalFileSystem fs;
  return fs;
}

}  // namespace volstream::brickstore

namespace volstream::brickstore::detail {

std::string errnoMessage() {
  return std::strerror(errno);
}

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
      throw Error(Errc::kIo, fmt::format("{}: read failed at byte {}: {}", path_, offset + done,
                                         errnoMessage()));
    }
    if (n == 0)
      throw Error(Errc::kTruncated, fmt::format("{}: file ends at byte {}, expected {} more bytes",
                                                path_, offset + done, out.size() - done));
    done += std::size_t(n);
  }
}

void byteSwapInPlace(std::span<std::byte> data, std::size_t width) {
  if (width <= 1) return;
  for (std::size_t i = 0; i + width <= data.size(); i += width)
    std::reverse(data.begin() + std::ptrdiff_t(i), data.begin() + std::ptrdiff_t(i + width));
}

}  // namespace volstream::brickstore::detail
