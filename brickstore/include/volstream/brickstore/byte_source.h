// The brick store's file-access seam (issue 12): the bytes a Store reads
// (ByteSource) and the files a build writes (FileSystem). The defaults are the
// local file system; tests substitute fault-injecting ones
// (tests/support/fault_injection.h), and a remote store (HTTP Range GETs)
// implements ByteSource the same way. Unused, the seam costs one virtual call
// beside each pread.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <system_error>

namespace volstream::brickstore {

/// What one readSome/writeSome did: `bytes` transferred, then `error` if it stopped.
struct IoResult {
  std::size_t bytes = 0;
  std::error_code error;
};

/// How reads of a source are best batched. The CPU brick cache reads bricks
/// whose payloads lie close together in the store with one read when
/// coalesceMaxBytes is non-zero (BrickCache, "Coalescing").
struct ReadHints {
  /// Payloads at most this many bytes apart may share one read; the bytes
  /// between them are read and dropped.
  std::uint64_t coalesceGapBytes = 0;
  /// The most bytes one shared read may span; 0: no coalescing, every brick is
  /// its own read (a local file: a pread costs no round trip).
  std::uint64_t coalesceMaxBytes = 0;
};

/// Random-access, read-only bytes of one store, fixed while the source lives.
/// Thread-safe: readSome may be called concurrently on one source (a Store shares
/// its source between all reader threads). Never throws.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  /// What the bytes are, for messages: a path or a URL.
  virtual const std::string& name() const = 0;
  /// The size in bytes, as of opening.
  virtual std::uint64_t size() const = 0;
  /// Which version of name() this source reads, as of opening: a local file's
  /// "dev:inode:size:mtime_ns" (of the descriptor, not the path), an HTTP
  /// resource's ETag. Equal name and identity: the same bytes.
  virtual std::string identity() const = 0;
  /// Reads up to out.size() bytes at `offset`. Fewer bytes and no error: the
  /// source ended (0 bytes) or the read was short (callers loop; readFully).
  /// Errors: the OS's errno as std::system_category (EIO, ...), or Errc::kIo
  /// for a transport failure of a remote source.
  virtual IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const = 0;
  /// How to batch reads of this source. The default, for sources where a read
  /// costs no round trip: no coalescing. A remote source, where every read is a
  /// request, asks for it (HttpSource: HttpOptions::coalesceGapBytes/MaxBytes).
  virtual ReadHints readHints() const { return {}; }
};

/// Reads exactly out.size() bytes at `offset`, looping over short reads and
/// EINTR. Returns {}, the source's error, or Errc::kTruncated when the source
/// ends first; `*stoppedAt` (if given) gets the offset of the failing read.
std::error_code readFully(const ByteSource& source, std::uint64_t offset, std::span<std::byte> out,
                          std::uint64_t* stoppedAt = nullptr);

/// Opens a local file read-only: one descriptor, pread, fstat for size() and
/// identity(). Throws Error(kIo) "PATH: cannot open: <strerror>" (also for a
/// directory).
std::shared_ptr<const ByteSource> openFileSource(const std::string& path);

/// One file being written (an AtomicFileWriter's temporary). Not thread-safe.
class WritableFile {
 public:
  virtual ~WritableFile() = default;  ///< closes the file if close() was not called
  /// Writes up to bytes.size() bytes at `offset` (a short write: callers loop).
  /// Errors: errno as std::system_category (ENOSPC, EIO, ...).
  virtual IoResult writeSome(std::uint64_t offset, std::span<const std::byte> bytes) = 0;
  /// fsync(2).
  virtual std::error_code sync() = 0;
  /// close(2); call once.
  virtual std::error_code close() = 0;
};

/// The file operations of a build: create, write, fsync, rename, remove, and
/// reading back what it wrote. Errors are errno as std::system_category;
/// openRead throws as openFileSource. Implementations must be thread-safe for
/// calls on distinct files.
class FileSystem {
 public:
  virtual ~FileSystem() = default;
  /// Creates (or truncates) `path` for writing; nullptr and `ec` set on failure.
  virtual std::unique_ptr<WritableFile> create(const std::string& path, std::error_code& ec) = 0;
  virtual std::shared_ptr<const ByteSource> openRead(const std::string& path) = 0;
  /// rename(2): atomically replaces `to`.
  virtual std::error_code rename(const std::string& from, const std::string& to) = 0;
  virtual std::error_code remove(const std::string& path) = 0;
  /// fsync of a directory, making a rename in it durable.
  virtual std::error_code syncDirectory(const std::string& dir) = 0;
};

/// The real file system (open/pwrite/fsync/rename). One shared instance.
FileSystem& localFileSystem();

}  // namespace volstream::brickstore
