// Write-to-temp, fsync, rename: a file that either appears whole or not at all.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>

#include <volstream/brickstore/byte_source.h>

namespace volstream::brickstore {

/// Writes `path` atomically. Bytes go to a temporary file beside it
/// (".NAME.tmp-PID-N"); commit() fsyncs it, renames it over `path` and fsyncs
/// the directory. Destroying the writer without commit() removes the temporary,
/// so a failed or killed write never replaces or damages an existing `path`
/// (a SIGKILL can leave the hidden temporary behind, never a partial `path`).
///
/// Every file operation goes through `fs` (the seam tests use to inject ENOSPC,
/// EIO and fsync failures); it must outlive the writer.
///
/// Errors: Error(kIo), one line naming the path, the operation and errno
/// ("out.vbs: write failed at byte 4096: No space left on device").
/// Not thread-safe.
class AtomicFileWriter {
 public:
  explicit AtomicFileWriter(const std::string& path, FileSystem& fs = localFileSystem());
  ~AtomicFileWriter();
  AtomicFileWriter(const AtomicFileWriter&) = delete;
  AtomicFileWriter& operator=(const AtomicFileWriter&) = delete;

  /// Appends bytes at the current end.
  void write(std::span<const std::byte> bytes);
  /// Writes bytes at `offset` (for back-patching headers); does not move the end.
  void writeAt(std::uint64_t offset, std::span<const std::byte> bytes);
  std::uint64_t size() const { return size_; }
  /// Makes the file durable and visible under `path`. Call once.
  void commit();

  const std::string& path() const { return path_; }
  const std::string& tempPath() const { return tempPath_; }

 private:
  std::string path_;
  std::string tempPath_;
  FileSystem& fs_;
  std::unique_ptr<WritableFile> file_;
  std::uint64_t size_ = 0;
  bool committed_ = false;
};

}  // namespace volstream::brickstore
