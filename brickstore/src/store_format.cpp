#include "store_format.h"

#include <xxhash.h>

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>
#include <volstream/codec/voxel_type.h>

namespace volstream::brickstore::format {
namespace {

static_assert(std::endian::native == std::endian::little,
              "the store is little-endian; big-endian hosts need byte swapping here");

// Little-endian field access at fixed offsets.
template <typename T>
void put(std::span<std::byte> out, std::size_t offset, T value) {
  std::memcpy(out.data() + offset, &value, sizeof(T));
}
template <typename T>
T get(std::span<const std::byte> in, std::size_t offset) {
  T v;
  std::memcpy(&v, in.data() + offset, sizeof(T));
  return v;
}

bool allZero(std::span<const std::byte> bytes) {
  for (std::byte b : bytes)
    if (b != std::byte{0}) return false;
  return true;
}

bool magicMatches(std::span<const std::byte> bytes) {
  return std::memcmp(bytes.data(), kMagic.data(), kMagic.size()) == 0;
}

Error corrupt(const std::string& path, const std::string& what) {
  return Error(Errc::kCorruptStore, fmt::format("{}: {}", path, what));
}

}  // namespace

std::uint64_t checksum(std::span<const std::byte> bytes) {
  return XXH64(bytes.data(), bytes.size(), 0);
}

std::array<std::byte, kHeaderSize> encodeHeader(const StoreHeader& h) {
  std::array<std::byte, kHeaderSize> b{};
  std::memcpy(b.data(), kMagic.data(), kMagic.size());
  put<std::uint32_t>(b, 8, h.version);
  put<std::uint32_t>(b, 12, std::uint32_t(kHeaderSize));
  put<std::uint64_t>(b, 16, h.dims.x);
  put<std::uint64_t>(b, 24, h.dims.y);
  put<std::uint64_t>(b, 32, h.dims.z);
  put<std::uint8_t>(b, 40, std::uint8_t(h.type));
  put<std::uint8_t>(b, 41, std::uint8_t(h.apronCoding));
  put<std::uint32_t>(b, 44, h.brickSize);
  put<std::uint32_t>(b, 48, h.apron);
  put<std::uint32_t>(b, 52, h.levelCount);
  for (int a = 0; a < 3; ++a) put<double>(b, 56 + 8 * std::size_t(a), h.spacing[std::size_t(a)]);
  put<double>(b, 80, h.background);
  put<double>(b, 88, h.valueMin);
  put<double>(b, 96, h.valueMax);
  put<std::uint64_t>(b, 104, h.nanCount);
  put<std::uint64_t>(b, 112, h.infCount);
  put<std::uint64_t>(b, 120, checksum(std::span(b).first(120)));
  return b;
}

StoreHeader parseHeader(std::span<const std::byte> b, const std::string& path) {
  if (b.size() < kHeaderSize)
    throw Error(Errc::kTruncated, fmt::format("{}: file too short for a store header", path));
  if (!magicMatches(b))
    throw Error(Errc::kBadMagic, fmt::format("{}: not a volstream store (bad magic)", path));
  StoreHeader h;
  h.version = get<std::uint32_t>(b, 8);
  if (h.version == 0 || h.version > kStoreVersion)
    throw Error(Errc::kUnsupportedVersion,
                fmt::format("{}: store version {} is not supported (this reader knows 1..{})", path,
                            h.version, kStoreVersion));
  if (!checksumMatches(b.first(120), get<std::uint64_t>(b, 120)))
    throw Error(Errc::kChecksumMismatch, fmt::format("{}: header checksum mismatch", path));
  if (get<std::uint32_t>(b, 12) != kHeaderSize)
    throw corrupt(path,
                  fmt::format("header size {} is not {}", get<std::uint32_t>(b, 12), kHeaderSize));
  h.dims = {get<std::uint64_t>(b, 16), get<std::uint64_t>(b, 24), get<std::uint64_t>(b, 32)};
  const auto type = codec::voxelTypeFromByte(get<std::uint8_t>(b, 40));
  if (!type) throw corrupt(path, fmt::format("unknown voxel type {}", get<std::uint8_t>(b, 40)));
  h.type = *type;
  // Byte 41 is the apron coding from version 3 on; before, it was reserved.
  const std::uint8_t coding = get<std::uint8_t>(b, 41);
  if (h.version < 3 && coding != 0)
    throw corrupt(path, fmt::format("reserved header byte 41 is {} in a version {} store", coding,
                                    h.version));
  if (coding > std::uint8_t(ApronCoding::kRebuilt))
    throw corrupt(path, fmt::format("unknown apron coding {}", coding));
  h.apronCoding = ApronCoding(coding);
  if (!allZero(b.subspan(42, 2))) throw corrupt(path, "reserved header bytes 42..43 are not zero");
  h.brickSize = get<std::uint32_t>(b, 44);
  h.apron = get<std::uint32_t>(b, 48);
  h.levelCount = get<std::uint32_t>(b, 52);
  for (int a = 0; a < 3; ++a) h.spacing[std::size_t(a)] = get<double>(b, 56 + 8 * std::size_t(a));
  h.background = get<double>(b, 80);
  h.valueMin = get<double>(b, 88);
  h.valueMax = get<double>(b, 96);
  h.nanCount = get<std::uint64_t>(b, 104);
  h.infCount = get<std::uint64_t>(b, 112);
  for (double s : h.spacing)
    if (!(s > 0) || !std::isfinite(s)) throw corrupt(path, fmt::format("spacing {} is invalid", s));
  // Empty bricks decode as copies of the background: it must be a value of
  // the voxel type (found by store_read_fuzz: a NaN background of a u8 store).
  const bool representable = codec::visitVoxelType(h.type, [&]<typename T>() {
    if constexpr (std::is_floating_point_v<T>)
      return std::isnan(h.background) || double(T(h.background)) == h.background;
    else
      return h.background >= double(std::numeric_limits<T>::lowest()) &&
             h.background <= double(std::numeric_limits<T>::max()) &&
             double(T(h.background)) == h.background;
  });
  if (!representable)
    throw corrupt(path, fmt::format("background {} is not a value of type {}", h.background,
                                    codec::toString(h.type)));
  return h;
}

std::array<std::byte, kFooterSize> encodeFooter(const Footer& f) {
  std::array<std::byte, kFooterSize> b{};
  put<std::uint64_t>(b, 0, f.sectionDirOffset);
  put<std::uint32_t>(b, 8, f.sectionCount);
  put<std::uint32_t>(b, 12, f.version);
  put<std::uint64_t>(b, 16, f.fileSize);
  put<std::uint64_t>(b, 24, f.sectionDirChecksum);
  put<std::uint64_t>(b, 48, checksum(std::span(b).first(48)));
  std::memcpy(b.data() + 56, kMagic.data(), kMagic.size());
  return b;
}

Footer parseFooter(std::span<const std::byte> b, const std::string& path) {
  if (b.size() != kFooterSize)
    throw Error(Errc::kTruncated, fmt::format("{}: file too short for a store footer", path));
  if (!magicMatches(b.subspan(56)))
    throw Error(Errc::kTruncated,
                fmt::format("{}: no store footer at the end of the file (truncated or not a "
                            "finished store)",
                            path));
  if (!checksumMatches(b.first(48), get<std::uint64_t>(b, 48)))
    throw Error(Errc::kChecksumMismatch, fmt::format("{}: footer checksum mismatch", path));
  Footer f;
  f.sectionDirOffset = get<std::uint64_t>(b, 0);
  f.sectionCount = get<std::uint32_t>(b, 8);
  f.version = get<std::uint32_t>(b, 12);
  f.fileSize = get<std::uint64_t>(b, 16);
  f.sectionDirChecksum = get<std::uint64_t>(b, 24);
  if (!allZero(b.subspan(32, 16))) throw corrupt(path, "reserved footer bytes 32..47 are not zero");
  return f;
}

std::vector<std::byte> encodeSections(const std::vector<Section>& sections) {
  std::vector<std::byte> b(sections.size() * kSectionEntrySize);
  for (std::size_t n = 0; n < sections.size(); ++n) {
    std::span<std::byte> e(b.data() + n * kSectionEntrySize, kSectionEntrySize);
    put<std::uint32_t>(e, 0, sections[n].type);
    put<std::uint32_t>(e, 4, sections[n].flags);
    put<std::uint64_t>(e, 8, sections[n].offset);
    put<std::uint64_t>(e, 16, sections[n].size);
    put<std::uint64_t>(e, 24, sections[n].checksum);
  }
  return b;
}

std::vector<Section> parseSections(std::span<const std::byte> b, const std::string& path) {
  if (b.size() % kSectionEntrySize != 0 || b.size() / kSectionEntrySize > kMaxSections)
    throw corrupt(path, fmt::format("section directory of {} bytes is invalid", b.size()));
  std::vector<Section> out(b.size() / kSectionEntrySize);
  for (std::size_t n = 0; n < out.size(); ++n) {
    auto e = b.subspan(n * kSectionEntrySize, kSectionEntrySize);
    out[n] = {get<std::uint32_t>(e, 0), get<std::uint32_t>(e, 4), get<std::uint64_t>(e, 8),
              get<std::uint64_t>(e, 16), get<std::uint64_t>(e, 24)};
    if (out[n].flags & ~kSectionRequired)
      throw corrupt(path, fmt::format("section {} has reserved flag bits set", n));
  }
  return out;
}

std::vector<std::byte> encodeLevelTable(const std::vector<LevelInfo>& levels) {
  std::vector<std::byte> b(levels.size() * kLevelRecordSize);
  for (std::size_t n = 0; n < levels.size(); ++n) {
    std::span<std::byte> e(b.data() + n * kLevelRecordSize, kLevelRecordSize);
    const LevelInfo& l = levels[n];
    put<std::uint64_t>(e, 0, l.dims.x);
    put<std::uint64_t>(e, 8, l.dims.y);
    put<std::uint64_t>(e, 16, l.dims.z);
    for (int a = 0; a < 3; ++a)
      put<std::uint32_t>(e, 24 + 4 * std::size_t(a), l.bricks[std::size_t(a)]);
    put<std::uint64_t>(e, 40, l.storedBricks);
    put<std::uint64_t>(e, 48, l.storedBytes);
    put<float>(e, 56, l.maxError);
    put<float>(e, 60, l.rmsError);
  }
  return b;
}

std::vector<LevelInfo> parseLevelTable(std::span<const std::byte> b, const std::string& path) {
  if (b.size() % kLevelRecordSize != 0)
    throw corrupt(path, fmt::format("level table of {} bytes is invalid", b.size()));
  std::vector<LevelInfo> out(b.size() / kLevelRecordSize);
  for (std::size_t n = 0; n < out.size(); ++n) {
    auto e = b.subspan(n * kLevelRecordSize, kLevelRecordSize);
    LevelInfo& l = out[n];
    l.dims = {get<std::uint64_t>(e, 0), get<std::uint64_t>(e, 8), get<std::uint64_t>(e, 16)};
    for (int a = 0; a < 3; ++a)
      l.bricks[std::size_t(a)] = get<std::uint32_t>(e, 24 + 4 * std::size_t(a));
    if (!allZero(e.subspan(36, 4)))
      throw corrupt(path, fmt::format("level {} record has reserved bytes set", n));
    l.storedBricks = get<std::uint64_t>(e, 40);
    l.storedBytes = get<std::uint64_t>(e, 48);
    l.maxError = get<float>(e, 56);
    l.rmsError = get<float>(e, 60);
  }
  return out;
}

std::vector<std::byte> encodeCodecState(const CodecStateRecord& record) {
  std::vector<std::byte> b(kCodecStateHeaderSize + record.state.size());
  put<std::uint8_t>(b, 0, record.codecId);
  if (!record.state.empty())  // (memcpy from an empty vector's null data is undefined)
    std::memcpy(b.data() + kCodecStateHeaderSize, record.state.data(), record.state.size());
  return b;
}

CodecStateRecord parseCodecState(std::span<const std::byte> b, const std::string& path) {
  if (b.size() < kCodecStateHeaderSize)
    throw corrupt(path, fmt::format("codec-state section of {} bytes is shorter than its {}-byte "
                                    "header",
                                    b.size(), kCodecStateHeaderSize));
  CodecStateRecord r;
  r.codecId = get<std::uint8_t>(b, 0);
  if (r.codecId == kEmptyCodecId) throw corrupt(path, "codec-state section for codec id 0");
  if (!allZero(b.subspan(1, kCodecStateHeaderSize - 1)))
    throw corrupt(path, "codec-state section has reserved bytes 1..7 set");
  r.state.assign(b.begin() + std::ptrdiff_t(kCodecStateHeaderSize), b.end());
  return r;
}

void encodeBrickEntry(const BrickInfo& info, std::span<std::byte, kBrickEntrySize> out) {
  std::memset(out.data(), 0, out.size());
  put<std::uint64_t>(out, 0, info.payloadOffset);
  put<std::uint32_t>(out, 8, info.payloadSize);
  put<std::uint8_t>(out, 12, info.codecId);
  put<float>(out, 16, info.min);
  put<float>(out, 20, info.max);
  put<float>(out, 24, info.mean);
  put<float>(out, 28, info.maxError);
  put<float>(out, 32, info.rmsError);
  put<std::uint64_t>(out, 40, info.checksum);
}

BrickInfo parseBrickEntry(std::span<const std::byte, kBrickEntrySize> b, const std::string& where) {
  BrickInfo info;
  info.payloadOffset = get<std::uint64_t>(b, 0);
  info.payloadSize = get<std::uint32_t>(b, 8);
  info.codecId = get<std::uint8_t>(b, 12);
  info.min = get<float>(b, 16);
  info.max = get<float>(b, 20);
  info.mean = get<float>(b, 24);
  info.maxError = get<float>(b, 28);
  info.rmsError = get<float>(b, 32);
  info.checksum = get<std::uint64_t>(b, 40);
  if (!allZero(std::span(b).subspan(13, 3)) || !allZero(std::span(b).subspan(36, 4)))
    throw Error(Errc::kCorruptStore, fmt::format("{}: reserved index bytes are not zero", where));
  if (info.empty() && (info.payloadOffset != 0 || info.payloadSize != 0 || info.checksum != 0))
    throw Error(Errc::kCorruptStore,
                fmt::format("{}: empty brick with a payload offset, size or checksum", where));
  return info;
}

bool sameBrickEntry(const BrickInfo& a, const BrickInfo& b) {
  std::array<std::byte, kBrickEntrySize> ea{}, eb{};
  encodeBrickEntry(a, ea);
  encodeBrickEntry(b, eb);
  return ea == eb;
}

BrickInfo implicitBrickEntry(double background, const LevelInfo& level) {
  BrickInfo e;
  e.min = e.max = e.mean = float(background);
  const bool measured = !std::isnan(level.maxError);
  e.maxError = e.rmsError = measured ? 0.0f : std::numeric_limits<float>::quiet_NaN();
  return e;
}

SparseBrickIndex sparseBrickIndex(std::span<const BrickInfo> dense,
                                  std::span<const std::uint64_t> firstOfLevel,
                                  std::span<const BrickInfo> implicit) {
  VS_CHECK(firstOfLevel.size() == implicit.size() + 1 && firstOfLevel.back() == dense.size());
  SparseBrickIndex index;
  index.present.assign((dense.size() + 63) / 64, 0);
  for (std::size_t L = 0; L < implicit.size(); ++L)
    for (std::uint64_t n = firstOfLevel[L]; n < firstOfLevel[L + 1]; ++n)
      if (!sameBrickEntry(dense[n], implicit[L])) {
        index.present[n / 64] |= std::uint64_t{1} << (n % 64);
        index.entries.push_back(dense[n]);
      }
  return index;
}

std::vector<std::byte> encodeSparseBrickIndex(const SparseBrickIndex& index) {
  const std::size_t words = index.present.size();
  std::vector<std::byte> out(8 * words + kBrickEntrySize * index.entries.size());
  for (std::size_t w = 0; w < words; ++w) put<std::uint64_t>(out, 8 * w, index.present[w]);
  for (std::size_t m = 0; m < index.entries.size(); ++m)
    encodeBrickEntry(index.entries[m],
                     std::span<std::byte, kBrickEntrySize>(
                         out.data() + 8 * words + m * kBrickEntrySize, kBrickEntrySize));
  return out;
}

SparseBrickIndex parseSparseBrickIndex(std::span<const std::byte> b, std::uint64_t totalBricks,
                                       const std::string& path) {
  const std::uint64_t words = (totalBricks + 63) / 64;
  if (b.size() / 8 < words)
    throw corrupt(path, fmt::format("brick index is {} bytes, shorter than the {}-byte bitmap of "
                                    "{} bricks",
                                    b.size(), 8 * words, totalBricks));
  SparseBrickIndex index;
  index.present.resize(words);
  std::uint64_t count = 0;
  for (std::uint64_t w = 0; w < words; ++w) {
    index.present[w] = get<std::uint64_t>(b, 8 * w);
    count += std::uint64_t(std::popcount(index.present[w]));
  }
  if (totalBricks % 64 != 0 && (index.present.back() >> (totalBricks % 64)) != 0)
    throw corrupt(
        path, fmt::format("brick index bitmap marks bricks past the last one ({})", totalBricks));
  const std::uint64_t entryBytes = b.size() - 8 * words;
  if (entryBytes != count * kBrickEntrySize)
    throw corrupt(path, fmt::format("brick index bitmap marks {} entries, which need {} bytes, "
                                    "but {} follow it",
                                    count, count * kBrickEntrySize, entryBytes));
  index.entries.reserve(count);
  for (std::uint64_t m = 0; m < count; ++m)
    index.entries.push_back(
        parseBrickEntry(std::span<const std::byte, kBrickEntrySize>(
                            b.data() + 8 * words + m * kBrickEntrySize, kBrickEntrySize),
                        path));
  return index;
}

}  // namespace volstream::brickstore::format
