#include "store_writer.h"

#include <limits>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>

#include "store_format.h"

namespace volstream::brickstore::detail {

StoreWriter::StoreWriter(const std::string& path, const OctreeLayout& layout, FileSystem& fs)
    : layout_(layout), fs_(fs), file_(path, fs), entries_(layout.totalBricks()) {
  static_assert(kPayloadStart == format::kHeaderSize);
  // The header is written last (it is final only then); reserve its bytes.
  const std::array<std::byte, format::kHeaderSize> zeros{};
  file_.write(zeros);
}

void StoreWriter::writePayload(const BrickKey& key, std::span<const std::byte> payload) {
  if (payload.size() > std::numeric_limits<std::uint32_t>::max())
    throw Error(Errc::kInvalidArgument,
                fmt::format("{}: brick {} payload of {} bytes exceeds 4 GiB", file_.path(),
                            key.toString(), payload.size()));
  VS_CHECK(!payload.empty());
  BrickInfo& e = entry(key);
  e.payloadOffset = file_.size();
  e.payloadSize = std::uint32_t(payload.size());
  e.checksum = format::checksum(payload);
  file_.write(payload);
}

void StoreWriter::finish(const StoreHeader& header, const std::vector<LevelInfo>& levelErrors,
                         const std::string& metadata,
                         const std::vector<format::CodecStateRecord>& codecStates) {
  std::vector<LevelInfo> levels(std::size_t(layout_.levelCount()));
  for (int L = 0; L < layout_.levelCount(); ++L) {
    LevelInfo& l = levels[std::size_t(L)];
    l.dims = layout_.levelDims(L);
    l.bricks = layout_.bricksPerAxis(L);
    l.maxError = levelErrors.at(std::size_t(L)).maxError;
    l.rmsError = levelErrors.at(std::size_t(L)).rmsError;
    const std::uint64_t first = layout_.firstIndexOfLevel(L);
    for (std::uint64_t n = first; n < first + layout_.brickCount(L); ++n)
      if (!entries_[n].empty()) {
        ++l.storedBricks;
        l.storedBytes += entries_[n].payloadSize;
      }
  }

  std::vector<format::Section> sections;
  auto addSection = [&](format::SectionType type, std::uint32_t flags,
                        std::span<const std::byte> bytes) {
    sections.push_back(
        {std::uint32_t(type), flags, file_.size(), bytes.size(), format::checksum(bytes)});
    file_.write(bytes);
  };
  addSection(format::SectionType::kLevelTable, format::kSectionRequired,
             format::encodeLevelTable(levels));
  if (header.version == 1) {
    // Version 1's dense index, an entry for every brick (`build
    // --format-version 1`, for readers that predate version 2).
    std::vector<std::byte> index(entries_.size() * format::kBrickEntrySize);
    for (std::size_t n = 0; n < entries_.size(); ++n)
      format::encodeBrickEntry(
          entries_[n], std::span<std::byte, format::kBrickEntrySize>(
                           index.data() + n * format::kBrickEntrySize, format::kBrickEntrySize));
    addSection(format::SectionType::kBrickIndex, format::kSectionRequired, index);
  } else {
    std::vector<BrickInfo> implicit;
    for (const LevelInfo& level : levels)
      implicit.push_back(format::implicitBrickEntry(header.background, level));
    addSection(format::SectionType::kSparseBrickIndex, format::kSectionRequired,
               format::encodeSparseBrickIndex(
                   format::sparseBrickIndex(entries_, layout_.levelStarts(), implicit)));
  }
  for (const format::CodecStateRecord& record : codecStates)
    addSection(format::SectionType::kCodecState, format::kSectionRequired,
               format::encodeCodecState(record));
  addSection(format::SectionType::kMetadata, 0, std::as_bytes(std::span(metadata)));

  const auto dir = format::encodeSections(sections);
  format::Footer footer;
  footer.sectionDirOffset = file_.size();
  footer.sectionCount = std::uint32_t(sections.size());
  footer.version = header.version;
  footer.sectionDirChecksum = format::checksum(dir);
  file_.write(dir);
  footer.fileSize = file_.size() + format::kFooterSize;
  file_.write(format::encodeFooter(footer));
  file_.writeAt(0, format::encodeHeader(header));
  file_.commit();
}

}  // namespace volstream::brickstore::detail
