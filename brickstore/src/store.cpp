#include <volstream/brickstore/store.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <list>
#include <mutex>
#include <unordered_map>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/http_source.h>
#include <volstream/codec/check.h>
#include <volstream/codec/errc.h>

#include "store_format.h"

namespace volstream::brickstore {

std::string BrickInfo::toString() const {
  if (empty()) return fmt::format("empty [min {} max {}]", min, max);
  return fmt::format("codec {} {} bytes at {} [min {} max {} mean {}] err max {} rms {}", codecId,
                     payloadSize, payloadOffset, min, max, mean, maxError, rmsError);
}

namespace {

std::vector<std::byte> readRange(const ByteSource& source, std::uint64_t offset,
                                 std::uint64_t size) {
  std::vector<std::byte> out(size);
  std::uint64_t at = offset;
  if (const std::error_code ec = readFully(source, offset, out, &at)) {
    if (ec == Errc::kTruncated)
      throw Error(Errc::kTruncated, fmt::format("{}: file ends at byte {}, expected {} more bytes",
                                                source.name(), at, offset + size - at));
    throw Error(Errc::kIo,
                fmt::format("{}: read failed at byte {}: {}", source.name(), at, ec.message()));
  }
  return out;
}

}  // namespace

/// Decoded interiors of recently read bricks, least recently used dropped
/// first: a store with rebuilt aprons reads each brick's neighbours, which
/// are mostly the next bricks asked for.
class Store::InteriorCache {
 public:
  using Interior = std::shared_ptr<const std::vector<std::byte>>;
  explicit InteriorCache(std::uint64_t capacityBytes) : capacity_(capacityBytes) {}

  Interior find(std::uint64_t brick) {
    const std::lock_guard lock(mutex_);
    const auto it = map_.find(brick);
    if (it == map_.end()) return nullptr;
    lru_.splice(lru_.begin(), lru_, it->second);
    return it->second->second;
  }

  void insert(std::uint64_t brick, Interior interior) {
    const std::lock_guard lock(mutex_);
    if (map_.contains(brick)) return;
    bytes_ += interior->size();
    lru_.emplace_front(brick, std::move(interior));
    map_.emplace(brick, lru_.begin());
    while (bytes_ > capacity_ && lru_.size() > 1) {
      bytes_ -= lru_.back().second->size();
      map_.erase(lru_.back().first);
      lru_.pop_back();
    }
  }

 private:
  std::mutex mutex_;
  std::uint64_t capacity_, bytes_ = 0;
  std::list<std::pair<std::uint64_t, Interior>> lru_;
  std::unordered_map<std::uint64_t, std::list<std::pair<std::uint64_t, Interior>>::iterator> map_;
};

std::string BrickReadError::toString() const {
  std::string s = fmt::format("{}: brick {}", store, key.toString());
  if (size) s += fmt::format(" ({} bytes at byte {})", size, offset);
  s += fmt::format(": {}", code.message());
  if (code.category() == std::system_category() || code.category() == std::generic_category())
    s += fmt::format(" (errno {})", code.value());
  if (failedAt) s += fmt::format(" at byte {}", *failedAt);
  return s;
}

std::shared_ptr<const Store> Store::open(const std::string& path) {
  static const codec::CodecRegistry builtins = codec::CodecRegistry::withBuiltins();
  return open(path, builtins);
}

std::shared_ptr<const Store> Store::open(const std::string& path,
                                         const codec::CodecRegistry& codecs) {
  // One descriptor, opened once: what is validated is what later reads see,
  // even if `path` is replaced (an atomic rebuild) meanwhile. An http(s) URL is
  // read through an HttpSource, pinned to the ETag it had at opening.
  return open(openByteSource(path), codecs);
}

std::shared_ptr<const Store> Store::open(std::shared_ptr<const ByteSource> source,
                                         const codec::CodecRegistry& codecs) {
  VS_CHECK(source != nullptr);
  const ByteSource& file = *source;
  const std::string& path = file.name();
  const std::uint64_t size = file.size();
  if (size < format::kHeaderSize + format::kFooterSize) {
    // Distinguish "not a store at all" from "a store cut short".
    if (size >= format::kMagic.size()) {
      const auto magic = readRange(file, 0, format::kMagic.size());
      if (std::memcmp(magic.data(), format::kMagic.data(), 8) != 0)
        throw Error(Errc::kBadMagic, fmt::format("{}: not a volstream store (bad magic)", path));
    }
    throw Error(Errc::kTruncated,
                fmt::format("{}: {} bytes is too short for a store (truncated)", path, size));
  }

  std::shared_ptr<Store> s(new Store());
  s->source_ = std::move(source);
  s->fileSize_ = size;
  s->header_ = format::parseHeader(readRange(file, 0, format::kHeaderSize), path);
  const format::Footer footer =
      format::parseFooter(readRange(file, size - format::kFooterSize, format::kFooterSize), path);
  if (footer.version != s->header_.version)
    throw Error(Errc::kCorruptStore,
                fmt::format("{}: footer version {} differs from header version {}", path,
                            footer.version, s->header_.version));
  if (footer.fileSize != size)
    throw Error(
        footer.fileSize > size ? Errc::kTruncated : Errc::kCorruptStore,
        fmt::format("{}: file is {} bytes but the footer records {}", path, size, footer.fileSize));
  const std::uint64_t dirBytes = std::uint64_t(footer.sectionCount) * format::kSectionEntrySize;
  if (footer.sectionCount > format::kMaxSections ||
      footer.sectionDirOffset != size - format::kFooterSize - dirBytes ||
      footer.sectionDirOffset < format::kHeaderSize)
    throw Error(Errc::kIndexOutOfRange,
                fmt::format("{}: section directory ({} entries at {}) is out of range", path,
                            footer.sectionCount, footer.sectionDirOffset));
  const auto dirBytesRead = readRange(file, footer.sectionDirOffset, dirBytes);
  if (!format::checksumMatches(dirBytesRead, footer.sectionDirChecksum))
    throw Error(Errc::kChecksumMismatch,
                fmt::format("{}: section directory checksum mismatch", path));
  const auto sections = format::parseSections(dirBytesRead, path);

  // Geometry first: the layout constructor rejects impossible dims, brick sizes
  // and aprons before anything is sized from them.
  try {
    s->layout_ = OctreeLayout(s->header_.dims, s->header_.brickSize, s->header_.apron);
  } catch (const Error& e) {
    throw Error(Errc::kCorruptStore,
                fmt::format("{}: header geometry is invalid: {}", path, e.what()));
  }
  if (s->header_.levelCount != std::uint32_t(s->layout_.levelCount()))
    throw Error(Errc::kCorruptStore,
                fmt::format("{}: header says {} levels, the geometry gives {}", path,
                            s->header_.levelCount, s->layout_.levelCount()));

  std::uint64_t payloadEnd = footer.sectionDirOffset;
  const format::Section* levelSection = nullptr;
  const format::Section* indexSection = nullptr;
  const format::Section* metadataSection = nullptr;
  std::vector<const format::Section*> stateSections;
  for (const auto& sec : sections) {
    if (sec.offset < format::kHeaderSize || sec.size > footer.sectionDirOffset ||
        sec.offset > footer.sectionDirOffset - sec.size)
      throw Error(Errc::kIndexOutOfRange,
                  fmt::format("{}: section type {} ({} bytes at {}) lies outside the file", path,
                              sec.type, sec.size, sec.offset));
    payloadEnd = std::min(payloadEnd, sec.offset);
    switch (static_cast<format::SectionType>(sec.type)) {
      case format::SectionType::kLevelTable:
        levelSection = &sec;
        break;
      case format::SectionType::kBrickIndex:
      case format::SectionType::kSparseBrickIndex: {
        // Version 1 has the dense index, version 2 the sparse one; never both.
        const bool dense = sec.type == std::uint32_t(format::SectionType::kBrickIndex);
        if (dense != (s->header_.version == 1) || indexSection)
          throw Error(
              Errc::kCorruptStore,
              fmt::format("{}: a {} brick index (section type {}) in a version {} store", path,
                          indexSection ? "second"
                          : dense      ? "dense"
                                       : "sparse",
                          sec.type, s->header_.version));
        indexSection = &sec;
        break;
      }
      case format::SectionType::kMetadata:
        metadataSection = &sec;
        break;
      case format::SectionType::kCodecState:
        stateSections.push_back(&sec);
        break;
      default:
        if (sec.flags & format::kSectionRequired)
          throw Error(Errc::kUnsupportedVersion,
                      fmt::format("{}: required section type {} is unknown to this reader", path,
                                  sec.type));
    }
  }
  if (!levelSection || !indexSection)
    throw Error(Errc::kCorruptStore, fmt::format("{}: level table or brick index missing", path));
  // The sections lie together between the payloads and the directory (every
  // builder writes them so): read them with one request, not one per section,
  // which is one round trip for a remote store (issue 13). Gaps or overlaps a
  // hostile file declares fall back to a read per section.
  std::uint64_t sectionBytesTotal = 0;
  for (const auto& sec : sections) sectionBytesTotal += sec.size;
  std::vector<std::byte> allSections;
  if (!sections.empty() && footer.sectionDirOffset - payloadEnd == sectionBytesTotal)
    allSections = readRange(file, payloadEnd, sectionBytesTotal);
  auto loadSection = [&](const format::Section& sec, const char* what) {
    auto bytes =
        allSections.empty()
            ? readRange(file, sec.offset, sec.size)
            : std::vector<std::byte>(
                  allSections.begin() + std::ptrdiff_t(sec.offset - payloadEnd),
                  allSections.begin() + std::ptrdiff_t(sec.offset - payloadEnd + sec.size));
    if (!format::checksumMatches(bytes, sec.checksum))
      throw Error(Errc::kChecksumMismatch, fmt::format("{}: {} checksum mismatch", path, what));
    return bytes;
  };

  s->levels_ = format::parseLevelTable(loadSection(*levelSection, "level table"), path);
  if (s->levels_.size() != std::size_t(s->layout_.levelCount()))
    throw Error(Errc::kCorruptStore, fmt::format("{}: level table has {} records, expected {}",
                                                 path, s->levels_.size(), s->layout_.levelCount()));
  for (int L = 0; L < s->layout_.levelCount(); ++L)
    if (s->levels_[std::size_t(L)].dims != s->layout_.levelDims(L) ||
        s->levels_[std::size_t(L)].bricks != s->layout_.bricksPerAxis(L))
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: level {} record disagrees with the geometry", path, L));

  const std::uint64_t total = s->layout_.totalBricks();
  for (const LevelInfo& level : s->levels_)
    s->implicit_.push_back(format::implicitBrickEntry(s->header_.background, level));
  format::SparseBrickIndex index;
  if (s->header_.version == 1) {
    // The dense index of version 1, held as version 2 holds it in memory.
    if (indexSection->size != total * format::kBrickEntrySize)
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: brick index is {} bytes, {} bricks need {}", path,
                              indexSection->size, total, total * format::kBrickEntrySize));
    const auto bytes = loadSection(*indexSection, "brick index");
    std::vector<BrickInfo> dense(total);
    for (std::uint64_t n = 0; n < total; ++n)
      dense[n] = format::parseBrickEntry(
          std::span<const std::byte, format::kBrickEntrySize>(
              bytes.data() + n * format::kBrickEntrySize, format::kBrickEntrySize),
          path);
    index = format::sparseBrickIndex(dense, s->layout_.levelStarts(), s->implicit_);
  } else {
    // The bitmap alone is one bit per brick: refuse a section smaller than it
    // before it is read (a hostile geometry cannot make us allocate more than
    // the file holds).
    if (indexSection->size / 8 < (total + 63) / 64)
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: brick index is {} bytes, shorter than the bitmap of {} bricks",
                              path, indexSection->size, total));
    index = format::parseSparseBrickIndex(loadSection(*indexSection, "brick index"), total, path);
  }
  s->indexFileBytes_ = indexSection->size;
  s->present_ = std::move(index.present);
  s->entries_ = std::move(index.entries);
  s->rank_.resize(s->present_.size());
  for (std::uint64_t w = 0, before = 0; w < s->present_.size(); ++w) {
    s->rank_[w] = before;
    before += std::uint64_t(std::popcount(s->present_[w]));
  }
  // Calls fn(n, entry) for every brick the index lists, in increasing n (the
  // implicit entries have no payload and no codec to check).
  auto forEachListed = [&](auto&& fn) {
    std::uint64_t m = 0;
    for (std::uint64_t w = 0; w < s->present_.size(); ++w)
      for (std::uint64_t bits = s->present_[w]; bits != 0; bits &= bits - 1, ++m)
        fn(64 * w + std::uint64_t(std::countr_zero(bits)), s->entries_[m]);
  };
  forEachListed([&](std::uint64_t n, const BrickInfo& info) {
    if (info.empty() ||
        (info.payloadSize != 0 && info.payloadOffset >= format::kHeaderSize &&
         info.payloadOffset <= payloadEnd && info.payloadSize <= payloadEnd - info.payloadOffset))
      return;
    throw Error(Errc::kIndexOutOfRange,
                fmt::format("{}: brick {} payload ({} bytes at {}) lies outside the payload "
                            "region [{}, {})",
                            path, s->layout_.keyAt(n).toString(), info.payloadSize,
                            info.payloadOffset, format::kHeaderSize, payloadEnd));
  });
  for (const format::Section* sec : stateSections) {
    format::CodecStateRecord record =
        format::parseCodecState(loadSection(*sec, "codec state"), path);
    const codec::CodecRegistry::Entry* entry = codecs.findNumeric(record.codecId);
    if (!entry || !entry->stateful())
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: codec-state section for codec id {}, which {}", path,
                              record.codecId, entry ? "has no state" : "is unknown"));
    for (const CodecState& other : s->codecStates_)
      if (other.codecId == record.codecId)
        throw Error(Errc::kCorruptStore,
                    fmt::format("{}: two codec-state sections for codec {}", path, entry->id));
    CodecState st;
    st.codecId = record.codecId;
    try {
      st.decoder = codecs.createFromState(record.codecId, record.state);
    } catch (const codec::CodecError& e) {
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: codec-state section of codec {} is invalid: {}", path, entry->id,
                              e.what()));
    }
    st.state = std::move(record.state);
    s->codecStates_.push_back(std::move(st));
  }
  // A brick of a stateful codec cannot be decoded without the store's state.
  forEachListed([&](std::uint64_t n, const BrickInfo& info) {
    if (info.empty()) return;
    const codec::CodecRegistry::Entry* entry = codecs.findNumeric(info.codecId);
    if (entry && entry->stateful() && s->codecState(info.codecId).empty())
      throw Error(Errc::kCorruptStore,
                  fmt::format("{}: brick {} uses codec {} (id {}) but the store has no codec-state "
                              "section for it",
                              path, s->layout_.keyAt(n).toString(), entry->id, info.codecId));
  });
  if (metadataSection) {
    auto bytes = loadSection(*metadataSection, "metadata");
    s->metadata_.assign(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  }
  s->payloadEnd_ = payloadEnd;
  if (s->header_.apronCoding == ApronCoding::kRebuilt)
    s->interiors_ = std::make_unique<InteriorCache>(
        std::max(kInteriorCacheBytes, 27 * s->payloadShape().byteSize()));
  return s;
}

Store::Store() = default;
Store::~Store() = default;
Store::Store(Store&&) noexcept = default;
Store& Store::operator=(Store&&) noexcept = default;

const std::string& Store::path() const {
  return source_->name();
}

codec::BrickShape Store::brickShape() const {
  const std::uint32_t n = layout_.storedEdge();
  return {header_.type, n, n, n};
}

codec::BrickShape Store::payloadShape() const {
  if (header_.apronCoding == ApronCoding::kStored) return brickShape();
  const std::uint32_t b = layout_.brickSize();
  return {header_.type, b, b, b};
}

const BrickInfo& Store::info(std::uint64_t linearIndex) const {
  VS_CHECK(linearIndex < layout_.totalBricks());
  const std::uint64_t word = present_[linearIndex / 64];
  const std::uint64_t below = (std::uint64_t{1} << (linearIndex % 64)) - 1;
  if ((word >> (linearIndex % 64)) & 1)
    return entries_[rank_[linearIndex / 64] + std::uint64_t(std::popcount(word & below))];
  int level = 0;
  while (linearIndex >= layout_.firstIndexOfLevel(level) + layout_.brickCount(level)) ++level;
  return implicit_[std::size_t(level)];
}

std::uint64_t Store::indexMemoryBytes() const {
  return 8 * (present_.size() + rank_.size()) + sizeof(BrickInfo) * entries_.size();
}

const BrickInfo* Store::find(const BrickKey& key) const {
  if (!layout_.contains(key)) return nullptr;
  return &info(layout_.linearIndex(key));
}

std::error_code Store::readPayload(const BrickKey& key, std::vector<std::byte>& out,
                                   BrickReadError* error) const {
  const BrickInfo* info = find(key);
  auto fail = [&](std::error_code ec, std::optional<std::uint64_t> at = std::nullopt) {
    if (error) {
      *error = {ec, path(), key, info ? info->payloadOffset : 0, info ? info->payloadSize : 0u, at};
    }
    return ec;
  };
  if (!info) return fail(Errc::kNoSuchBrick);
  out.resize(info->payloadSize);
  std::uint64_t at = info->payloadOffset;
  if (const std::error_code ec = readFully(*source_, info->payloadOffset, out, &at))
    return fail(ec, at);
  if (!format::checksumMatches(out, info->checksum)) return fail(Errc::kChecksumMismatch);
  return {};
}

std::error_code Store::readBrick(const BrickKey& key, const codec::CodecRegistry& codecs,
                                 std::span<std::byte> out, BrickReadError* error) const {
  const BrickInfo* info = find(key);
  if (!info) {
    if (error) *error = {Errc::kNoSuchBrick, path(), key, 0, 0, std::nullopt};
    return Errc::kNoSuchBrick;
  }
  const codec::BrickShape shape = brickShape();
  VS_CHECK_EQ(out.size(), shape.byteSize());
  if (info->empty()) {
    fillBrick(shape, header_.background, out);
    return {};
  }
  if (header_.apronCoding == ApronCoding::kRebuilt) return assembleBrick(key, codecs, out, error);
  auto fail = [&](std::error_code ec) {
    if (error) *error = {ec, path(), key, info->payloadOffset, info->payloadSize, std::nullopt};
    return ec;
  };
  const codec::Codec* dec = decoder(info->codecId, codecs);
  if (!dec) return fail(codec::Errc::kUnknownCodec);
  thread_local std::vector<std::byte> payload;
  if (auto ec = readPayload(key, payload, error)) return ec;
  // The codec's own error (codec::Errc), not a generic one: it says what is
  // wrong with the payload; `ec == Condition::kDecodeFailed` still matches it.
  if (const std::error_code ec = dec->decode(shape, payload, out)) return fail(ec);
  return {};
}

std::error_code Store::interior(const BrickKey& key, const BrickInfo& info,
                                const codec::CodecRegistry& codecs,
                                std::shared_ptr<const std::vector<std::byte>>& out,
                                BrickReadError* error,
                                std::optional<std::span<const std::byte>> payload) const {
  const std::uint64_t n = layout_.linearIndex(key);
  if ((out = interiors_->find(n))) return {};
  const codec::BrickShape shape = payloadShape();
  auto voxels = std::make_shared<std::vector<std::byte>>(shape.byteSize());
  if (info.empty()) {
    // Every stored voxel of an empty brick is the background, its interior too.
    fillBrick(shape, header_.background, *voxels);
  } else {
    auto fail = [&](std::error_code ec) {
      if (error) *error = {ec, path(), key, info.payloadOffset, info.payloadSize, std::nullopt};
      return ec;
    };
    const codec::Codec* dec = decoder(info.codecId, codecs);
    if (!dec) return fail(codec::Errc::kUnknownCodec);
    thread_local std::vector<std::byte> read;
    if (!payload) {
      if (auto ec = readPayload(key, read, error)) return ec;
      payload = read;
    }
    if (const std::error_code ec = dec->decode(shape, *payload, *voxels)) return fail(ec);
  }
  interiors_->insert(n, voxels);
  out = std::move(voxels);
  return {};
}

std::error_code Store::assembleBrick(const BrickKey& key, const codec::CodecRegistry& codecs,
                                     std::span<std::byte> out, BrickReadError* error) const {
  // Stored voxel u of an axis is level voxel p = i*B - A + u, clamped to the
  // level as the builder clamps it; it lies in the interior of brick p / B,
  // one of i - 1, i, i + 1 (FORMAT.md "Apron coding").
  const std::uint32_t B = layout_.brickSize(), A = layout_.apron(), n = layout_.storedEdge();
  const Dims& d = layout_.levelDims(int(key.level));
  const std::array<std::uint64_t, 3> size{d.x, d.y, d.z};
  const std::array<std::uint32_t, 3> at{key.i, key.j, key.k};
  std::array<std::vector<std::uint32_t>, 3> owner, local;
  std::array<std::array<bool, 3>, 3> used{};
  for (int a = 0; a < 3; ++a) {
    owner[a].resize(n);
    local[a].resize(n);
    for (std::uint32_t u = 0; u < n; ++u) {
      const std::int64_t p = std::int64_t(at[a]) * B - A + u;
      const std::uint64_t q =
          std::uint64_t(std::clamp<std::int64_t>(p, 0, std::int64_t(size[a]) - 1));
      owner[a][u] = std::uint32_t(q / B + 1 - at[a]);
      local[a][u] = std::uint32_t(q % B);
      used[a][owner[a][u]] = true;
    }
  }
  std::array<std::shared_ptr<const std::vector<std::byte>>, 27> parts;
  for (std::uint32_t oz = 0; oz < 3; ++oz)
    for (std::uint32_t oy = 0; oy < 3; ++oy)
      for (std::uint32_t ox = 0; ox < 3; ++ox) {
        if (!used[0][ox] || !used[1][oy] || !used[2][oz]) continue;
        const BrickKey nb{key.level, key.i + ox - 1, key.j + oy - 1, key.k + oz - 1};
        const BrickInfo* info = find(nb);
        VS_CHECK(info != nullptr);
        if (auto ec = interior(nb, *info, codecs, parts[(oz * 3 + oy) * 3 + ox], error)) return ec;
      }
  codec::visitVoxelType(header_.type, [&]<typename T>() {
    T* dst = reinterpret_cast<T*>(out.data());
    const std::size_t plane = std::size_t(B) * B;
    for (std::uint32_t w = 0; w < n; ++w)
      for (std::uint32_t v = 0; v < n; ++v) {
        const std::size_t row = local[2][w] * plane + std::size_t(local[1][v]) * B;
        const std::size_t part = (owner[2][w] * 3 + owner[1][v]) * 3;
        for (std::uint32_t u = 0; u < n; ++u)
          *dst++ = reinterpret_cast<const T*>(parts[part + owner[0][u]]->data())[row + local[0][u]];
      }
  });
  return {};
}

void Store::readBricks(std::span<const BrickKey> keys, const codec::CodecRegistry& codecs,
                       std::span<const std::span<std::byte>> outs,
                       std::span<std::error_code> errors) const {
  VS_CHECK_EQ(keys.size(), outs.size());
  VS_CHECK_EQ(keys.size(), errors.size());
  // The stored bricks take part in the shared read; the rest (empty, unknown)
  // are readBrick's business and cost no I/O.
  std::uint64_t first = std::numeric_limits<std::uint64_t>::max(), end = 0;
  std::size_t stored = 0;
  for (std::size_t i = 0; i < keys.size(); ++i) {
    const BrickInfo* info = find(keys[i]);
    if (!info || info->empty()) continue;
    ++stored;
    first = std::min(first, info->payloadOffset);
    end = std::max(end, info->payloadOffset + info->payloadSize);
  }
  if (stored < 2 || end - first > kMaxReadSpanBytes) {
    for (std::size_t i = 0; i < keys.size(); ++i) errors[i] = readBrick(keys[i], codecs, outs[i]);
    return;
  }
  thread_local std::vector<std::byte> span;
  span.resize(std::size_t(end - first));
  std::uint64_t stoppedAt = end;
  const std::error_code readError = readFully(*source_, first, span, &stoppedAt);
  const codec::BrickShape shape = brickShape();
  for (std::size_t i = 0; i < keys.size(); ++i) {
    const BrickInfo* info = find(keys[i]);
    if (!info || info->empty()) {
      errors[i] = readBrick(keys[i], codecs, outs[i]);
      continue;
    }
    VS_CHECK_EQ(outs[i].size(), shape.byteSize());
    // Bytes before the point where the read stopped arrived whole; a brick
    // reaching past it has the read's error, as its own read would have.
    if (readError && info->payloadOffset + info->payloadSize > stoppedAt) {
      errors[i] = readError;
      continue;
    }
    const std::span<const std::byte> payload = std::span<const std::byte>(span).subspan(
        std::size_t(info->payloadOffset - first), info->payloadSize);
    if (!format::checksumMatches(payload, info->checksum)) {
      errors[i] = Errc::kChecksumMismatch;
      continue;
    }
    if (header_.apronCoding == ApronCoding::kRebuilt) {
      // The interiors first, all of them, so that assembling one brick finds
      // its neighbours in this batch already decoded.
      std::shared_ptr<const std::vector<std::byte>> decoded;
      errors[i] = interior(keys[i], *info, codecs, decoded, nullptr, payload);
      continue;
    }
    const codec::Codec* dec = decoder(info->codecId, codecs);
    errors[i] =
        dec ? dec->decode(shape, payload, outs[i]) : make_error_code(codec::Errc::kUnknownCodec);
  }
  if (header_.apronCoding == ApronCoding::kRebuilt)
    for (std::size_t i = 0; i < keys.size(); ++i) {
      const BrickInfo* info = find(keys[i]);
      if (info && !info->empty() && !errors[i])
        errors[i] = assembleBrick(keys[i], codecs, outs[i], nullptr);
    }
}

const codec::Codec* Store::decoder(std::uint8_t codecId, const codec::CodecRegistry& codecs) const {
  for (const CodecState& st : codecStates_)
    if (st.codecId == codecId) return st.decoder.get();
  const codec::CodecRegistry::Entry* entry = codecs.findNumeric(codecId);
  return entry ? entry->decoder.get() : nullptr;
}

std::span<const std::byte> Store::codecState(std::uint8_t codecId) const {
  for (const CodecState& st : codecStates_)
    if (st.codecId == codecId) return st.state;
  return {};
}

void fillBrick(const codec::BrickShape& shape, double value, std::span<std::byte> out) {
  VS_CHECK_EQ(out.size(), shape.byteSize());
  codec::visitVoxelType(shape.type, [&]<typename T>() {
    T* v = reinterpret_cast<T*>(out.data());
    T t;
    if constexpr (std::is_floating_point_v<T>)
      t = T(value);
    else
      t = T(std::clamp(std::round(value), double(std::numeric_limits<T>::lowest()),
                       double(std::numeric_limits<T>::max())));
    std::fill(v, v + shape.voxelCount(), t);
  });
}

}  // namespace volstream::brickstore
