// Byte layouts of the store file (brickstore/FORMAT.md), as pure encode/parse
// functions over byte spans so that readers, writers and fuzzers share them.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <volstream/brickstore/store.h>

namespace volstream::brickstore::format {

inline constexpr std::array<std::uint8_t, 8> kMagic{0x89, 'V', 'B', 'S', 0x0D, 0x0A, 0x1A, 0x0A};
inline constexpr std::size_t kHeaderSize = 128;
inline constexpr std::size_t kFooterSize = 64;
inline constexpr std::size_t kSectionEntrySize = 32;
inline constexpr std::size_t kLevelRecordSize = 64;
inline constexpr std::size_t kBrickEntrySize = 48;
inline constexpr std::uint32_t kMaxSections = 64;
inline constexpr std::size_t kCodecStateHeaderSize = 8;

enum class SectionType : std::uint32_t {
  kLevelTable = 1,
  kBrickIndex = 2,
  kMetadata = 3,
  kCodecState = 4,  ///< trained state of one codec (vq codebooks), required
  /// Version 2's brick index: an occupancy bitmap and entries for the bricks
  /// it marks only (FORMAT.md "Brick index, version 2"), required.
  kSparseBrickIndex = 5,
};
inline constexpr std::uint32_t kSectionRequired = 1u;

struct Footer {
  std::uint64_t sectionDirOffset = 0;
  std::uint32_t sectionCount = 0;
  std::uint32_t version = kStoreVersion;
  std::uint64_t fileSize = 0;
  std::uint64_t sectionDirChecksum = 0;
};

struct Section {
  std::uint32_t type = 0;
  std::uint32_t flags = 0;
  std::uint64_t offset = 0;
  std::uint64_t size = 0;
  std::uint64_t checksum = 0;
};

std::uint64_t checksum(std::span<const std::byte> bytes);
/// checksum(bytes) == expected. In fuzzing builds
/// (FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION, tests/fuzz/CMakeLists.txt) always
/// true, as zstd and OpenSSL do, so that mutated inputs reach the level table,
/// the index and the payload decoders instead of stopping at the first hash.
inline bool checksumMatches(std::span<const std::byte> bytes, std::uint64_t expected) {
#ifdef FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION
  (void)bytes;
  (void)expected;
  return true;
#else
  return checksum(bytes) == expected;
#endif
}

std::array<std::byte, kHeaderSize> encodeHeader(const StoreHeader& h);
/// Throws Error (kBadMagic, kUnsupportedVersion, kChecksumMismatch, kCorruptStore)
/// with `path` in the message.
StoreHeader parseHeader(std::span<const std::byte> bytes, const std::string& path);

std::array<std::byte, kFooterSize> encodeFooter(const Footer& f);
Footer parseFooter(std::span<const std::byte> bytes, const std::string& path);

std::vector<std::byte> encodeSections(const std::vector<Section>& sections);
std::vector<Section> parseSections(std::span<const std::byte> bytes, const std::string& path);

std::vector<std::byte> encodeLevelTable(const std::vector<LevelInfo>& levels);
std::vector<LevelInfo> parseLevelTable(std::span<const std::byte> bytes, const std::string& path);

/// A codec-state section (FORMAT.md "Codec state"): the codec's numeric id and
/// the bytes of codec::Codec::state().
struct CodecStateRecord {
  std::uint8_t codecId = 0;
  std::vector<std::byte> state;
};
std::vector<std::byte> encodeCodecState(const CodecStateRecord& record);
/// Throws Error(kCorruptStore) for a short section, codec id 0 or reserved bytes set.
CodecStateRecord parseCodecState(std::span<const std::byte> bytes, const std::string& path);

void encodeBrickEntry(const BrickInfo& info, std::span<std::byte, kBrickEntrySize> out);
/// Parses one entry; `where` names it in messages ("store.vbs: brick L0(1,2,3)").
BrickInfo parseBrickEntry(std::span<const std::byte, kBrickEntrySize> bytes,
                          const std::string& where);
/// Whether two entries encode to the same 48 bytes (NaN errors included).
bool sameBrickEntry(const BrickInfo& a, const BrickInfo& b);

/// The entry a version-2 index leaves out for a brick of a level whose
/// record is `level` (FORMAT.md "Brick index, version 2"): empty, min = max =
/// mean = background, both errors 0, or NaN when the level's errors were not
/// measured.
BrickInfo implicitBrickEntry(double background, const LevelInfo& level);

/// Version 2's index in memory as in the file: bit n of `present` (word n/64,
/// bit n%64) marks brick n (the dense numbering of FORMAT.md) as having an
/// entry, and `entries` holds those entries in increasing n.
struct SparseBrickIndex {
  std::vector<std::uint64_t> present;
  std::vector<BrickInfo> entries;
};
/// The version-2 index of every brick's entry (`dense`, in dense order):
/// entries equal to implicit[level] are left out. `firstOfLevel` holds the
/// dense number of each level's first brick and the total at the end.
SparseBrickIndex sparseBrickIndex(std::span<const BrickInfo> dense,
                                  std::span<const std::uint64_t> firstOfLevel,
                                  std::span<const BrickInfo> implicit);
/// The section's bytes: the bitmap's words, then the entries.
std::vector<std::byte> encodeSparseBrickIndex(const SparseBrickIndex& index);
/// Parses a version-2 index of `totalBricks` bricks. Throws Error(kCorruptStore)
/// for a size that does not match the bitmap's count, bitmap bits past the last
/// brick, or an entry with reserved bytes set or an empty entry with a payload.
/// Sizes are checked before anything is allocated from them.
SparseBrickIndex parseSparseBrickIndex(std::span<const std::byte> bytes, std::uint64_t totalBricks,
                                       const std::string& path);

}  // namespace volstream::brickstore::format
