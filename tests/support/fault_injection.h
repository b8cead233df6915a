// Fault injection through the brick store's file-access seam
// (<volstream/brickstore/byte_source.h>): a ByteSource that fails or shortens
// reads of chosen byte ranges, and a FileSystem whose writes, fsync or rename
// fail. For the brickstore, render and server tests; header-only, uses only
// brickstore's public API.
//
//   auto faulty = std::make_shared<FaultySource>(brickstore::openFileSource(path));
//   auto store = brickstore::Store::open(faulty, codecs);
//   faulty->failReads(info->payloadOffset, info->payloadSize);  // EIO from now on
//   faulty->clear();                                            // healthy again
#pragma once

#include <cerrno>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <system_error>

#include <volstream/brickstore/byte_source.h>

namespace volstream::testing {

/// Wraps a source; reads that overlap a failing range fail with its errno
/// (`times` reads, or all while the fault stays: -1); shortReads(n) makes every
/// read return at most n bytes. Thread-safe.
class FaultySource final : public brickstore::ByteSource {
 public:
  explicit FaultySource(std::shared_ptr<const brickstore::ByteSource> inner)
      : inner_(std::move(inner)) {}

  void failReads(std::uint64_t offset, std::uint64_t size, int error = EIO, int times = -1) {
    std::lock_guard lock(mutex_);
    fault_ = Fault{offset, offset + size, error, times};
  }
  void shortReads(std::size_t maxBytes) {
    std::lock_guard lock(mutex_);
    shortBytes_ = maxBytes;
  }
  void clear() {
    std::lock_guard lock(mutex_);
    fault_.reset();
    shortBytes_ = 0;
  }
  /// Reads that failed because of the fault, ever.
  std::uint64_t injected() const {
    std::lock_guard lock(mutex_);
    return injected_;
  }
  std::uint64_t reads() const {
    std::lock_guard lock(mutex_);
    return reads_;
  }

  const std::string& name() const override { return inner_->name(); }
  std::uint64_t size() const override { return inner_->size(); }
  std::string identity() const override { return inner_->identity(); }
  brickstore::IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    {
      std::lock_guard lock(mutex_);
      ++reads_;
      if (fault_ && fault_->times != 0 && offset < fault_->end &&
          offset + out.size() > fault_->begin) {
        if (fault_->times > 0) --fault_->times;
        ++injected_;
        return {0, std::error_code(fault_->error, std::system_category())};
      }
      if (shortBytes_ && out.size() > shortBytes_) out = out.first(shortBytes_);
    }
    return inner_->readSome(offset, out);
  }

 private:
  struct Fault {
    std::uint64_t begin, end;
    int error;
    int times;
  };
  std::shared_ptr<const brickstore::ByteSource> inner_;
  mutable std::mutex mutex_;
  mutable std::optional<Fault> fault_;
  std::size_t shortBytes_ = 0;
  mutable std::uint64_t injected_ = 0, reads_ = 0;
};

/// The local file system, with faults: the write that would pass byte
/// `failWritesAt` of a file fails with `writeError` (ENOSPC, EIO), fsync or
/// rename fail with their errno, and shortWrites(n) caps every write at n bytes.
/// Set the fields before the build; single-threaded use (the store writer).
class FaultyFileSystem final : public brickstore::FileSystem {
 public:
  std::optional<std::uint64_t> failWritesAt;
  int writeError = ENOSPC;
  int syncError = 0;    ///< errno for fsync, 0: succeeds
  int renameError = 0;  ///< errno for rename, 0: succeeds
  std::size_t shortWrites = 0;
  std::uint64_t writesFailed = 0, syncs = 0, renames = 0;

  std::unique_ptr<brickstore::WritableFile> create(const std::string& path,
                                                   std::error_code& ec) override {
    auto inner = brickstore::localFileSystem().create(path, ec);
    if (!inner) return nullptr;
    return std::make_unique<File>(*this, std::move(inner));
  }
  std::shared_ptr<const brickstore::ByteSource> openRead(const std::string& path) override {
    return brickstore::localFileSystem().openRead(path);
  }
  std::error_code rename(const std::string& from, const std::string& to) override {
    ++renames;
    if (renameError) return {renameError, std::system_category()};
    return brickstore::localFileSystem().rename(from, to);
  }
  std::error_code remove(const std::string& path) override {
    return brickstore::localFileSystem().remove(path);
  }
  std::error_code syncDirectory(const std::string& dir) override {
    return brickstore::localFileSystem().syncDirectory(dir);
  }

 private:
  class File final : public brickstore::WritableFile {
   public:
    File(FaultyFileSystem& fs, std::unique_ptr<brickstore::WritableFile> inner)
        : fs_(fs), inner_(std::move(inner)) {}
    brickstore::IoResult writeSome(std::uint64_t offset,
                                   std::span<const std::byte> bytes) override {
      if (fs_.shortWrites && bytes.size() > fs_.shortWrites) bytes = bytes.first(fs_.shortWrites);
      if (fs_.failWritesAt && offset + bytes.size() > *fs_.failWritesAt) {
        // Like a full disk: what fits before the limit is written, then the error.
        const std::uint64_t room = offset < *fs_.failWritesAt ? *fs_.failWritesAt - offset : 0;
        if (room > 0) return inner_->writeSome(offset, bytes.first(std::size_t(room)));
        ++fs_.writesFailed;
        return {0, std::error_code(fs_.writeError, std::system_category())};
      }
      return inner_->writeSome(offset, bytes);
    }
    std::error_code sync() override {
      ++fs_.syncs;
      if (fs_.syncError) return {fs_.syncError, std::system_category()};
      return inner_->sync();
    }
    std::error_code close() override { return inner_->close(); }

   private:
    FaultyFileSystem& fs_;
    std::unique_ptr<brickstore::WritableFile> inner_;
  };
};

}  // namespace volstream::testing
