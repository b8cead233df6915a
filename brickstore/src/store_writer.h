// Writes a store file (FORMAT.md): payloads as they come, then the sections,
// the directory, the footer and the final header, atomically.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <volstream/brickstore/atomic_file.h>
#include <volstream/brickstore/store.h>

#include "store_format.h"

namespace volstream::brickstore::detail {

class StoreWriter {
 public:
  /// Writes through `fs` (which must outlive the writer).
  StoreWriter(const std::string& path, const OctreeLayout& layout,
              FileSystem& fs = localFileSystem());

  /// Appends a payload for `key` and fills the entry's offset, size and checksum.
  void writePayload(const BrickKey& key, std::span<const std::byte> payload);
  BrickInfo& entry(const BrickKey& key) { return entries_[layout_.linearIndex(key)]; }
  std::vector<BrickInfo>& entries() { return entries_; }
  /// Path of the temporary file, readable (fileSystem().openRead) while the writer is open.
  const std::string& tempPath() const { return file_.tempPath(); }
  FileSystem& fileSystem() const { return fs_; }
  std::uint64_t payloadBytes() const { return file_.size() - kPayloadStart; }

  /// Writes level table (stored counts and bytes recomputed from the entries;
  /// errors from `levelErrors`), index, one codec-state section per record of
  /// `codecStates`, metadata, directory, footer and header; then fsyncs and
  /// renames into place.
  void finish(const StoreHeader& header, const std::vector<LevelInfo>& levelErrors,
              const std::string& metadata,
              const std::vector<format::CodecStateRecord>& codecStates = {});
  std::uint64_t fileBytes() const { return file_.size(); }

 private:
  static constexpr std::uint64_t kPayloadStart = 128;
  OctreeLayout layout_;
  FileSystem& fs_;
  AtomicFileWriter file_;
  std::vector<BrickInfo> entries_;
};

}  // namespace volstream::brickstore::detail
