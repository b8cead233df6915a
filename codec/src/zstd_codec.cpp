// The "zstd" codec (numeric id 2): an optional byte shuffle (Blosc's "shuffle"
// filter: byte b of every voxel goes to plane b) followed by one zstd frame.
// Lossless. Layout and what a decoder rejects: brickstore/FORMAT.md, "Brick payloads", section
// "zstd".
//
// | parameter | values | default | meaning                                        |
// |-----------|--------|---------|------------------------------------------------|
// | level     | 1..19  | 3       | zstd compression level                         |
// | shuffle   | 0, 1   | 1       | byte-shuffle multi-byte voxels before zstd     |
//
// Shuffling puts the slowly varying high bytes of smooth u16/i16/f32 data next to
// each other, which zstd's match finder and entropy stage both exploit; the
// measurement that chose the default is in brickstore/FORMAT.md ("Brick payloads").
#include <algorithm>
#include <bit>
#include <cstring>
#include <memory>
#include <new>
#include <stdexcept>

#include <zstd.h>

#include <volstream/codec/check.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>

#include "params.h"
#include "zstd_frame.h"

namespace volstream::codec::detail {
namespace {

static_assert(std::endian::native == std::endian::little,
              "zstd payloads hold little-endian voxels; a big-endian host needs a byte swap here");

constexpr std::uint8_t kShuffleFlag = 0x01;
constexpr std::uint8_t kReservedFlags = static_cast<std::uint8_t>(~kShuffleFlag);
constexpr int kDefaultLevel = 3;

// Per-thread buffer for the shuffled bytes. It grows to the largest brick the
// thread has handled (shape.byteSize(), within the decoder's allocation bound)
// and is reused, so the hot decode path does not allocate.
std::span<std::byte> threadScratch(std::size_t size) {
  thread_local std::vector<std::byte> scratch;
  if (scratch.size() < size) scratch.resize(size);
  return {scratch.data(), size};
}

// Byte shuffle of `count` elements of K bytes: dst[b * count + i] = src[i * K + b].
template <std::size_t K>
void shuffleBytes(const std::byte* src, std::byte* dst, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i)
    for (std::size_t b = 0; b < K; ++b) dst[b * count + i] = src[i * K + b];
}

template <std::size_t K>
void unshuffleBytes(const std::byte* src, std::byte* dst, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i)
    for (std::size_t b = 0; b < K; ++b) dst[i * K + b] = src[b * count + i];
}

void shuffle(std::size_t elementSize, std::span<const std::byte> src, std::span<std::byte> dst) {
  VS_CHECK_EQ(src.size(), dst.size());
  const std::size_t count = src.size() / elementSize;
  switch (elementSize) {
    case 2:
      return shuffleBytes<2>(src.data(), dst.data(), count);
    case 4:
      return shuffleBytes<4>(src.data(), dst.data(), count);
  }
  VS_CHECK(false && "shuffle: unsupported element size");
}

void unshuffle(std::size_t elementSize, std::span<const std::byte> src, std::span<std::byte> dst) {
  VS_CHECK_EQ(src.size(), dst.size());
  const std::size_t count = src.size() / elementSize;
  switch (elementSize) {
    case 2:
      return unshuffleBytes<2>(src.data(), dst.data(), count);
    case 4:
      return unshuffleBytes<4>(src.data(), dst.data(), count);
  }
  VS_CHECK(false && "unshuffle: unsupported element size");
}

class ZstdCodec final : public Codec {
 public:
  ZstdCodec(int level, bool shuffle) : level_(level), shuffle_(shuffle) {}

  std::string_view id() const override { return "zstd"; }
  bool lossless() const override { return true; }

  std::vector<std::byte> encode(const BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    if (voxels.size() != shape.byteSize())
      throw CodecError(Errc::kSizeMismatch, "zstd: encode got " + std::to_string(voxels.size()) +
                                                " bytes for a " + shape.toString() + " brick (" +
                                                std::to_string(shape.byteSize()) + " bytes)");
    const std::size_t elementSize = bytesPerVoxel(shape.type);
    // Shuffling one-byte voxels is the identity; the flag stays clear so that each
    // brick has exactly one encoding (the decoder rejects the flag for them).
    const bool shuffled = shuffle_ && elementSize > 1;

    std::span<const std::byte> source = voxels;
    std::vector<std::byte> planes;
    if (shuffled) {
      planes.resize(voxels.size());
      shuffle(elementSize, voxels, planes);
      source = planes;
    }

    std::vector<std::byte> payload;
    payload.reserve(1 + ZSTD_compressBound(source.size()));
    payload.push_back(std::byte{shuffled ? kShuffleFlag : std::uint8_t{0}});
    compressFrame(source, level_, payload, "zstd");
    return payload;
  }

  std::error_code decode(const BrickShape& shape, std::span<const std::byte> payload,
                         std::span<std::byte> out) const override {
    if (out.size() != shape.byteSize()) return Errc::kSizeMismatch;
    if (payload.empty()) return Errc::kTruncatedPayload;

    const auto flags = std::to_integer<std::uint8_t>(payload[0]);
    if (flags & kReservedFlags) return Errc::kBadPayloadHeader;
    const std::size_t elementSize = bytesPerVoxel(shape.type);
    const bool shuffled = (flags & kShuffleFlag) != 0;
    if (shuffled && elementSize == 1) return Errc::kBadPayloadHeader;

    // The frame rules (magic, walk, trailing bytes, content size == S) are the
    // shared ones of zstd_frame.h.
    const std::span<std::byte> target = shuffled ? threadScratch(out.size()) : out;
    if (const std::error_code ec = decompressFrame(payload.subspan(1), target)) return ec;
    if (shuffled) unshuffle(elementSize, target, out);
    return {};
  }

 private:
  int level_;
  bool shuffle_;
};

}  // namespace

CodecRegistry::Entry zstdCodecEntry() {
  return {
      .id = "zstd",
      .numericId = 2,
      .summary = "byte shuffle + zstd (lossless)",
      .parameters = "level: 1..19 (default 3); shuffle: 0|1 (default 1)",
      .factory = [](const CodecParams& params) -> std::unique_ptr<Codec> {
        const ParamReader reader("zstd", params, {"level", "shuffle"});
        const auto level = static_cast<int>(reader.integer("level", 1, 19, kDefaultLevel));
        const bool shuffle = reader.integer("shuffle", 0, 1, 1) != 0;
        return std::make_unique<ZstdCodec>(level, shuffle);
      },
  };
}

}  // namespace volstream::codec::detail
