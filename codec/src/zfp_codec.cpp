// The "zfp" codec (numeric id 5): Lindstrom's ZFP (libzfp 1.0) over the brick as
// one 3D array of binary32 values, in fixed-accuracy or fixed-rate mode. It is
// the codec a user would pick instead of "wavelet" and is measured beside it
// (tests/bench/codec_rd). Layout and what a decoder rejects:
// brickstore/FORMAT.md, "Brick payloads", section "zfp".
//
// | parameter | values       | default          | meaning                                      |
// |-----------|--------------|------------------|----------------------------------------------|
// | tolerance | > 0          | 1 (if no rate)   | fixed accuracy: every voxel within tolerance |
// | rate      | 0.0625..32   | -                | fixed rate, compressed bits per voxel        |
//
// Integer voxels are converted to binary32 exactly (u8, u16 and i16 all fit) and
// the decoded values rounded and clamped back to the type. ZFP has no
// representation for NaN and infinity, so non-finite f32 voxels are replaced by
// a finite neighbour before compression and restored bit-exact from an
// exception list. In fixed-accuracy mode the encoder decodes its own stream
// and adds every voxel that ZFP's error bound missed (ZFP's bound is relative to
// each 4^3 block's largest exponent, so a block mixing huge and tiny values can
// miss it; so can rounding back to an integer type) to the same list, which
// makes `tolerance` a guarantee, checked after rounding. ZFP's own tolerance
// is the largest power of two not above the one given (zfp_stream_set_accuracy).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <new>
#include <stdexcept>

#include <zfp.h>

#include <volstream/codec/check.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>

#include "params.h"
#include "payload_io.h"

namespace volstream::codec::detail {
namespace {

/// Payload kinds (FORMAT.md "zfp": byte 0).
enum class Kind : std::uint8_t { kStored = 0, kConstant = 1, kAccuracy = 2, kRate = 3 };

/// minexp values a fixed-accuracy payload may carry (ZFP_MIN_EXP .. binary64's top).
constexpr int kMinExponent = ZFP_MIN_EXP;
constexpr int kMaxExponent = 1023;
/// Zero bytes after a copy of the stream: one block can read at most
/// ZFP_MAX_BITS bits, so a block that starts inside the stream never reads past
/// this padding, whatever the stream's bits say.
constexpr std::size_t kStreamPadding = ZFP_MAX_BITS / 8 + 16;

struct Settings {
  Kind kind = Kind::kAccuracy;
  double tolerance = 1.0;
  double rate = 0;
};

/// ZFP's per-block parameters for a payload: (minbits, maxbits, maxprec, minexp).
struct BlockParams {
  unsigned minbits, maxbits, maxprec;
  int minexp;
};

BlockParams accuracyParams(int minexp) {
  return {ZFP_MIN_BITS, ZFP_MAX_BITS, ZFP_MAX_PREC, minexp};
}
BlockParams rateParams(unsigned bits) {
  return {bits, bits, ZFP_MAX_PREC, ZFP_MIN_EXP};
}

struct BitstreamCloser {
  void operator()(bitstream* s) const { stream_close(s); }
};
struct ZfpStreamCloser {
  void operator()(zfp_stream* s) const { zfp_stream_close(s); }
};
struct ZfpFieldFree {
  void operator()(zfp_field* f) const { zfp_field_free(f); }
};

/// An open ZFP stream reading or writing `buffer` with the given parameters.
class ZfpStream {
 public:
  ZfpStream(void* buffer, std::size_t bytes, const BlockParams& p)
      : bits_(stream_open(buffer, bytes)), zfp_(zfp_stream_open(bits_.get())) {
    if (!bits_ || !zfp_) throw std::bad_alloc();
    VS_CHECK(zfp_stream_set_params(zfp_.get(), p.minbits, p.maxbits, p.maxprec, p.minexp));
    zfp_stream_rewind(zfp_.get());
  }
  zfp_stream* get() const { return zfp_.get(); }
  bitstream* bits() const { return bits_.get(); }

 private:
  std::unique_ptr<bitstream, BitstreamCloser> bits_;
  std::unique_ptr<zfp_stream, ZfpStreamCloser> zfp_;
};

/// Per-thread copy of a stream with zero padding; grows to the largest stream
/// seen, which the header check bounds by the brick's byte size.
std::span<std::uint8_t> threadStreamCopy(std::span<const std::byte> stream) {
  thread_local std::vector<std::uint8_t> buffer;
  const std::size_t size = stream.size() + kStreamPadding;
  if (buffer.size() < size) buffer.resize(size);
  if (!stream.empty()) std::memcpy(buffer.data(), stream.data(), stream.size());
  std::fill(buffer.begin() + std::ptrdiff_t(stream.size()), buffer.begin() + std::ptrdiff_t(size),
            std::uint8_t{0});
  return {buffer.data(), size};
}

/// Decodes the ZFP stream of a brick block by block (ZFP's serial order: blocks
/// of 4^3 voxels, x fastest, partial blocks at the far edges), writing voxels of
/// type T. Returns the number of stream bits the blocks used, or nullopt when a
/// block reads past `streamBits` (a hostile or truncated stream).
template <typename T>
std::optional<std::uint64_t> decodeBlocks(const BrickShape& shape, std::span<std::uint8_t> buffer,
                                          std::uint64_t streamBits, const BlockParams& params,
                                          std::span<std::byte> out) {
  ZfpStream zs(buffer.data(), buffer.size(), params);
  float block[64];
  const std::size_t nx = shape.nx, ny = shape.ny, nz = shape.nz;
  for (std::size_t z0 = 0; z0 < nz; z0 += 4)
    for (std::size_t y0 = 0; y0 < ny; y0 += 4)
      for (std::size_t x0 = 0; x0 < nx; x0 += 4) {
        zfp_decode_block_float_3(zs.get(), block);
        if (stream_rtell(zs.bits()) > streamBits) return std::nullopt;
        const std::size_t bx = std::min<std::size_t>(4, nx - x0);
        const std::size_t by = std::min<std::size_t>(4, ny - y0);
        const std::size_t bz = std::min<std::size_t>(4, nz - z0);
        for (std::size_t z = 0; z < bz; ++z)
          for (std::size_t y = 0; y < by; ++y) {
            const std::size_t row = ((z0 + z) * ny + y0 + y) * nx + x0;
            const float* src = block + 16 * z + 4 * y;
            for (std::size_t x = 0; x < bx; ++x) {
              if constexpr (std::is_same_v<T, float>)
                storeVoxel(out, row + x, src[x]);
              else
                storeVoxel(out, row + x, roundToInteger<T>(src[x]));
            }
          }
      }
  return stream_rtell(zs.bits());
}

void writePrologue(ByteWriter& w, Kind kind, const BrickShape& shape) {
  w.u8(std::uint8_t(kind));
  w.u8(std::uint8_t(shape.type));
  w.varint(shape.nx);
  w.varint(shape.ny);
  w.varint(shape.nz);
}

#define VS_READ_VARINT(reader, var)                                   \
  do {                                                                \
    const ReadStatus s_ = (reader).varint(var);                       \
    if (s_ == ReadStatus::kTruncated) return Errc::kTruncatedPayload; \
    if (s_ == ReadStatus::kMalformed) return Errc::kBadPayloadHeader; \
  } while (0)

std::error_code decodePayload(const BrickShape& shape, std::span<const std::byte> payload,
                              std::span<std::byte> out) {
  if (out.size() != shape.byteSize()) return Errc::kSizeMismatch;
  ByteReader r(payload);
  std::uint8_t kindByte, typeByte;
  if (!r.u8(kindByte)) return Errc::kTruncatedPayload;
  if (kindByte > std::uint8_t(Kind::kRate)) return Errc::kBadPayloadHeader;
  const Kind kind = Kind(kindByte);
  if (!r.u8(typeByte)) return Errc::kTruncatedPayload;
  if (!voxelTypeFromByte(typeByte)) return Errc::kBadPayloadHeader;
  if (VoxelType(typeByte) != shape.type) return Errc::kSizeMismatch;
  for (std::uint32_t extent : {shape.nx, shape.ny, shape.nz}) {
    std::uint64_t v;
    VS_READ_VARINT(r, v);
    if (v != extent) return Errc::kSizeMismatch;
  }
  const std::size_t w = bytesPerVoxel(shape.type);
  const std::uint64_t n = shape.voxelCount();
  if (kind == Kind::kStored || kind == Kind::kConstant) {
    const std::size_t size = kind == Kind::kStored ? out.size() : w;
    std::span<const std::byte> body;
    if (!r.take(size, body)) return Errc::kTruncatedPayload;
    if (!r.atEnd()) return Errc::kTrailingBytes;
    if (kind == Kind::kStored) {
      if (!out.empty()) std::memcpy(out.data(), body.data(), out.size());
    } else {
      for (std::size_t i = 0; i < out.size(); i += w) std::memcpy(out.data() + i, body.data(), w);
    }
    return {};
  }

  BlockParams params{};
  if (kind == Kind::kAccuracy) {
    std::int16_t minexp;
    if (!r.scalar(minexp)) return Errc::kTruncatedPayload;
    if (minexp < kMinExponent || minexp > kMaxExponent) return Errc::kBadPayloadHeader;
    params = accuracyParams(minexp);
  } else {
    std::uint16_t bits;
    if (!r.scalar(bits)) return Errc::kTruncatedPayload;
    if (bits < 1 || bits > ZFP_MAX_BITS) return Errc::kBadPayloadHeader;
    params = rateParams(bits);
  }
  std::uint64_t exceptions = 0, exceptionBytes = 0, streamBytes = 0;
  VS_READ_VARINT(r, exceptions);
  if (exceptions > n) return Errc::kBadPayloadHeader;
  if (exceptions) {
    VS_READ_VARINT(r, exceptionBytes);
    if (exceptionBytes < exceptions * (1 + w) || exceptionBytes > maxExceptionBytes(exceptions, w))
      return Errc::kBadPayloadHeader;
  }
  VS_READ_VARINT(r, streamBytes);
  if (streamBytes == 0) return Errc::kBadPayloadHeader;
  // A valid stream is never larger than the brick (the encoder stores the
  // voxels instead), which bounds the copy below by S plus the padding.
  if (streamBytes > shape.byteSize()) return Errc::kLimitExceeded;
  std::span<const std::byte> stream, exceptionStream;
  if (!r.take(std::size_t(streamBytes), stream)) return Errc::kTruncatedPayload;
  if (!r.take(std::size_t(exceptionBytes), exceptionStream)) return Errc::kTruncatedPayload;
  if (!r.atEnd()) return Errc::kTrailingBytes;

  const std::span<std::uint8_t> buffer = threadStreamCopy(stream);
  const std::optional<std::uint64_t> used = visitVoxelType(shape.type, [&]<typename T>() {
    return decodeBlocks<T>(shape, buffer, streamBytes * 8, params, out);
  });
  // The blocks must end in the stream's last byte, and the bits after them be 0.
  if (!used || (*used + 7) / 8 != streamBytes) return Errc::kCorruptEntropy;
  if (*used % 8 && (buffer[std::size_t(*used / 8)] >> (*used % 8)) != 0)
    return Errc::kCorruptEntropy;
  return applyExceptions(
      {reinterpret_cast<const std::uint8_t*>(exceptionStream.data()), exceptionStream.size()},
      exceptions, w, out);
}

#undef VS_READ_VARINT

template <typename T>
std::vector<std::byte> encodeBrick(const Settings& settings, const BrickShape& shape,
                                   std::span<const std::byte> voxels) {
  std::vector<std::byte> payload;
  ByteWriter w(payload);
  if (shape.voxelCount() == 0) {
    writePrologue(w, Kind::kStored, shape);
    return payload;
  }
  if (bitwiseConstant(shape, voxels)) {
    writePrologue(w, Kind::kConstant, shape);
    w.bytes(voxels.data(), bytesPerVoxel(shape.type));
    return payload;
  }
  const std::size_t n = shape.voxelCount();
  // The values ZFP sees: non-finite voxels take the last finite value before them.
  std::vector<float> values(n);
  std::vector<std::uint8_t> finite(n, 1);
  float fill = 0;
  for (std::size_t i = 0; i < n; ++i)
    if (std::isfinite(float(loadVoxel<T>(voxels, i)))) {
      fill = float(loadVoxel<T>(voxels, i));
      break;
    }
  for (std::size_t i = 0; i < n; ++i) {
    const float v = float(loadVoxel<T>(voxels, i));
    if (std::isfinite(v)) {
      fill = v;
    } else {
      finite[i] = 0;
    }
    values[i] = fill;
  }

  BlockParams params{};
  {
    zfp_stream* probe = zfp_stream_open(nullptr);
    if (!probe) throw std::bad_alloc();
    if (settings.kind == Kind::kAccuracy)
      zfp_stream_set_accuracy(probe, settings.tolerance);
    else
      zfp_stream_set_rate(probe, settings.rate, zfp_type_float, 3, zfp_false);
    zfp_stream_params(probe, &params.minbits, &params.maxbits, &params.maxprec, &params.minexp);
    zfp_stream_close(probe);
  }
  std::unique_ptr<zfp_field, ZfpFieldFree> field(
      zfp_field_3d(values.data(), zfp_type_float, shape.nx, shape.ny, shape.nz));
  if (!field) throw std::bad_alloc();
  std::vector<std::uint8_t> buffer;
  {
    ZfpStream sizing(nullptr, 0, params);
    buffer.resize(zfp_stream_maximum_size(sizing.get(), field.get()) + kStreamPadding);
  }
  std::size_t written = 0;
  {
    ZfpStream zs(buffer.data(), buffer.size(), params);
    written = zfp_compress(zs.get(), field.get());
    if (written == 0) throw std::runtime_error("zfp: compression failed for " + shape.toString());
  }
  // Decode with the decoder's own routine: its bit count defines the stream's
  // length (whatever word size libzfp was built with) and its output is what
  // the exception list is checked against.
  std::vector<std::byte> decoded(shape.byteSize());
  std::fill(buffer.begin() + std::ptrdiff_t(written), buffer.end(), std::uint8_t{0});
  const std::optional<std::uint64_t> used =
      decodeBlocks<T>(shape, buffer, std::uint64_t(buffer.size()) * 8, params, decoded);
  VS_CHECK(used.has_value());
  const std::size_t streamBytes = std::size_t((*used + 7) / 8);
  if (*used % 8) buffer[*used / 8] &= std::uint8_t((1u << (*used % 8)) - 1);

  ExceptionList exceptions;
  for (std::size_t i = 0; i < n; ++i) {
    bool keep = !finite[i];
    if (!keep && settings.kind == Kind::kAccuracy)
      keep = std::fabs(double(loadVoxel<T>(voxels, i)) - double(loadVoxel<T>(decoded, i))) >
             settings.tolerance;
    if (keep) exceptions.add(std::uint32_t(i), voxels.data() + i * sizeof(T), sizeof(T));
  }
  std::vector<std::uint8_t> exceptionBytes;
  exceptions.serialize(exceptionBytes);

  writePrologue(w, settings.kind, shape);
  if (settings.kind == Kind::kAccuracy)
    w.i16(std::int16_t(params.minexp));
  else
    w.u16(std::uint16_t(params.maxbits));
  w.varint(exceptions.size());
  if (exceptions.size()) w.varint(exceptionBytes.size());
  w.varint(streamBytes);
  w.bytes(buffer.data(), streamBytes);
  w.bytes(exceptionBytes.data(), exceptionBytes.size());
  // Store the voxels when ZFP does not pay (random data, or too many exceptions);
  // this also keeps every valid stream within the decoder's size limit.
  if (payload.size() >= shape.byteSize() || streamBytes > shape.byteSize()) {
    payload.clear();
    writePrologue(w, Kind::kStored, shape);
    w.bytes(voxels.data(), voxels.size());
  }
  return payload;
}

class ZfpCodec final : public Codec {
 public:
  explicit ZfpCodec(Settings settings) : settings_(settings) {}

  std::string_view id() const override { return "zfp"; }
  bool lossless() const override { return false; }

  std::vector<std::byte> encode(const BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    checkEncodeInput("zfp", shape, voxels);
    return visitVoxelType(shape.type,
                          [&]<typename T>() { return encodeBrick<T>(settings_, shape, voxels); });
  }

  std::error_code decode(const BrickShape& shape, std::span<const std::byte> payload,
                         std::span<std::byte> out) const override {
    return decodePayload(shape, payload, out);
  }

 private:
  Settings settings_;
};

}  // namespace

CodecRegistry::Entry zfpCodecEntry() {
  return {
      .id = "zfp",
      .numericId = 5,
      .summary = "ZFP (libzfp) fixed accuracy or fixed rate (lossy)",
      .parameters = "tolerance: > 0 (default 1); rate: 0.0625..32 bits/voxel (fixed rate)",
      .factory = [](const CodecParams& params) -> std::unique_ptr<Codec> {
        const ParamReader reader("zfp", params, {"tolerance", "rate"});
        Settings s;
        if (params.contains("tolerance") && params.contains("rate"))
          throw CodecError(Errc::kBadParameter, "zfp: give either tolerance or rate, not both");
        if (params.contains("rate")) {
          s.kind = Kind::kRate;
          s.rate = reader.real("rate", 0.0625, 32, 1);
        } else {
          s.tolerance = reader.real("tolerance", std::numeric_limits<double>::min(),
                                    std::numeric_limits<double>::max(), 1.0);
        }
        return std::make_unique<ZfpCodec>(s);
      },
  };
}

}  // namespace volstream::codec::detail
