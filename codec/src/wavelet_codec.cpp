// The "wavelet" codec (numeric id 3): a 3D separable lifting wavelet per brick,
// dead-zone uniform quantisation, and either zstd over a run-length layout
// (kinds 2 and 3; the default) or octree set partitioning with an adaptive
// binary range coder (kind 4, octree_coder.h: 14-17% fewer bits, decoding at
// a third of the speed). Wavelet compression of bricked
// volumes follows the course notes, ch. 48.1 (Nguyen & Saupe's blockwise
// scheme: each brick is transformed and coded on its own, so any brick decodes
// alone). Layout, arithmetic and what a decoder rejects: brickstore/FORMAT.md,
// "Brick payloads", section "wavelet".
//
// | parameter | values          | default             | meaning                                |
// |-----------|-----------------|---------------------|----------------------------------------|
// | mode      | lossy, lossless | lossy               | lossless: integer CDF 5/3, bit-exact   |
// | max_error | > 0             | 1 (if no psnr/step) | guaranteed max abs error, every voxel  |
// | psnr      | 1..200 (dB)     | -                   | target PSNR of the volume (trained) or |
// |           |                 |                     | of each brick (untrained)              |
// | range     | > 0             | the volume's/brick's| range in the PSNR definition           |
// | step      | > 0             | -                   | one quantiser step for every brick     |
// | entropy   | zstd, octree    | zstd                | lossy coefficients as kind 2 or kind 4 |
// | levels    | 0..8            | min(4, shape allows)| decomposition levels                   |
//
// max_error is a guarantee: the encoder decodes what it wrote (with the exact
// arithmetic the format fixes) and stores a correction for every voxel outside
// the bound, so every decoded voxel is within E of the original; for integer
// types the bound holds after rounding, and an E below 1 means lossless. psnr
// is the volume's when the codec is trained (the builder does this: it hands
// trained() the store's level-0 bricks, or a uniform sample of at most 1024 of
// them): one quantiser step for every brick of every level, searched so that the
// estimated PSNR of level 0 (20 log10(range / RMSE) over every voxel, empty
// bricks included, range = the volume's finite value range) is P + 0.05 to
// P + 0.45 dB; the builder measures the PSNR it got. Untrained, psnr chooses
// each brick's step by bisection so that the brick's PSNR (range = the brick's)
// is at least P. step fixes the step (no bound). Non-finite f32 voxels are
// filled from a neighbour before the transform and restored bit-exact from an
// exception list; lossless mode keeps every bit of every voxel.
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <optional>
#include <stdexcept>

#include <volstream/codec/check.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/worker_pool.h>

#include "octree_coder.h"
#include "params.h"
#include "payload_io.h"
#include "wavelet_transform.h"
#include "zstd_frame.h"

namespace volstream::codec::detail {
namespace {

/// Payload kinds (FORMAT.md "wavelet": byte 0).
enum class Kind : std::uint8_t {
  kStored = 0,
  kConstant = 1,
  kLossy = 2,     ///< CDF 9/7, run-length tokens + zstd (the layout before kind 4)
  kLossless = 3,  ///< CDF 5/3, run-length tokens + zstd
  kOctree = 4,    ///< CDF 9/7, octree set partitioning + range coder (octree_coder.h)
};

constexpr int kDefaultLevels = 4;
/// zstd level of the final frame; candidates are sized with the faster kTrialZstdLevel.
constexpr int kZstdLevel = 19;
constexpr int kTrialZstdLevel = 3;
/// Largest quantised magnitude (lossy) and coefficient magnitudes (lossless) a
/// payload may hold; with them no decoder arithmetic can overflow.
constexpr std::uint64_t kMaxLossyMagnitude = std::uint64_t{1} << 24;
constexpr std::uint64_t kMaxLosslessMagnitude32 = std::uint64_t{1} << 30;
constexpr std::uint64_t kMaxLosslessMagnitude64 = std::uint64_t{1} << 40;
/// Largest |k| of a correction, and largest integer correction step.
constexpr std::uint64_t kMaxCorrection = std::uint64_t{1} << 31;
constexpr float kMaxIntegerCorrectionStep = 65535.0f;
/// A finite f32 brick whose magnitudes reach 2^100 is not transformed lossily:
/// the binary32 transform could overflow. It is coded lossless (or stored).
constexpr float kMaxLossyMagnitudeValue = 0x1p100f;
/// Dead-zone rounding offset of the quantiser (encoder only): q = floor(|c|/step + xi).
constexpr double kDeadZoneRounding = 0.35;
/// Steps tried for max_error are multiples kStepGrid^k of kFirstStepFactor times
/// the pre-rounding tolerance, k in [kMinStepIndex, kMaxStepIndex]: a larger
/// step costs fewer coefficient bits but more corrections, and where the sum is
/// smallest depends on the data.
constexpr double kFirstStepFactor = 1.5;
constexpr double kStepGrid = 1.25;
constexpr int kMinStepIndex = -4, kMaxStepIndex = 10;
constexpr int kPsnrBisections = 8;

/// Bytes the frame's content may decompress to, for a brick of n voxels; checked
/// before anything is allocated (FORMAT.md "wavelet", "Limits").
constexpr std::uint64_t contentCap(std::uint64_t n) {
  return 8 * n + 1024;
}

/// Largest bytes of one varint holding values <= v.
constexpr std::uint64_t varintBytes(std::uint64_t v) {
  std::uint64_t n = 1;
  while (v >= 0x80) {
    v >>= 7;
    ++n;
  }
  return n;
}

// ---------------------------------------------------------------------------
// Settings.

struct Settings {
  enum class Mode { kMaxError, kPsnr, kStep, kLossless };
  Mode mode = Mode::kMaxError;
  double maxError = 1.0;
  double psnr = 0;
  double step = 0;      // kStep: the header step of every brick
  bool octree = false;  // lossy coefficients as kind 4 (else kind 2)
  std::optional<double> range;
  int levels = -1;  // -1: min(kDefaultLevels, what the shape allows)
};

int levelsFor(const Settings& settings, const std::array<std::uint32_t, 3>& dims) {
  const int useful = maxUsefulLevels(dims);
  return std::min(useful, settings.levels < 0 ? kDefaultLevels : settings.levels);
}

// ---------------------------------------------------------------------------
// Scan order: band by band (WaveletPlan::bands), each band row by row.

/// Calls f(band, offset, length) for each row of each band in coding order.
template <typename F>
void forEachRow(const WaveletPlan& plan, F&& f) {
  const std::size_t nx = plan.dims[0], ny = plan.dims[1];
  for (std::size_t band = 0; band < plan.bands.size(); ++band) {
    const WaveletPlan::Box& box = plan.bands[band];
    for (std::uint32_t z = 0; z < box.size[2]; ++z)
      for (std::uint32_t y = 0; y < box.size[1]; ++y)
        f(band, ((std::size_t(box.origin[2]) + z) * ny + box.origin[1] + y) * nx + box.origin[0],
          std::size_t(box.size[0]));
  }
}

/// Quantiser step of each band for header step `step` (FORMAT.md: binary64
/// step / bandGain, limited to FLT_MAX, rounded once to binary32).
std::vector<float> bandSteps(const WaveletPlan& plan, float step) {
  std::vector<float> steps;
  steps.reserve(plan.bands.size());
  for (const WaveletPlan::Box& box : plan.bands)
    steps.push_back(float(
        std::min(double(step) / bandGain(plan, box), double(std::numeric_limits<float>::max()))));
  return steps;
}

/// The run-length layout's three streams (FORMAT.md "wavelet", "Coefficients").
struct TokenStreams {
  std::vector<std::uint8_t> runs, mags;
  std::vector<std::byte> signs;
  std::uint64_t count = 0;
};

template <typename I>
void tokenize(const WaveletPlan& plan, const I* q, TokenStreams& t) {
  t.runs.clear();
  t.mags.clear();
  t.signs.clear();
  t.count = 0;
  std::uint64_t run = 0;
  std::uint8_t signByte = 0;
  forEachRow(plan, [&](std::size_t, std::size_t offset, std::size_t length) {
    for (std::size_t x = 0; x < length; ++x) {
      const I v = q[offset + x];
      if (v == 0) {
        ++run;
        continue;
      }
      appendVarint(t.runs, run);
      run = 0;
      const std::uint64_t m = v < 0 ? std::uint64_t(-std::int64_t(v)) : std::uint64_t(v);
      appendVarint(t.mags, m - 1);
      if (v < 0) signByte |= std::uint8_t(1u << (t.count & 7));
      if ((++t.count & 7) == 0) {
        t.signs.push_back(std::byte{signByte});
        signByte = 0;
      }
    }
  });
  if (t.count & 7) t.signs.push_back(std::byte{signByte});
}

/// Dequantised coefficient of magnitude index m >= 1 (FORMAT.md: binary32,
/// (float(m) + rho) * step, negated for a set sign bit).
inline float dequantise(std::int32_t m, bool negative, float rho, float step) {
  const float c = (float(m) + rho) * step;
  return negative ? -c : c;
}

/// Parses the token streams into `coef` (n values, zero-filled here): each
/// nonzero value goes through `value(m, negative, band)`. Returns kCorruptEntropy when
/// the streams disagree with each other or with the brick.
template <typename C, typename ValueFn>
std::error_code parseTokens(const WaveletPlan& plan, std::span<const std::uint8_t> runs,
                            std::span<const std::uint8_t> mags, std::span<const std::byte> signs,
                            std::uint64_t count, std::uint64_t maxMagnitude, C* coef, std::size_t n,
                            ValueFn value) {
  std::fill(coef, coef + n, C(0));
  const std::uint8_t* rp = runs.data();
  const std::uint8_t* re = rp + runs.size();
  const std::uint8_t* mp = mags.data();
  const std::uint8_t* me = mp + mags.size();
  std::uint64_t left = count, k = 0, run = 0;
  bool bad = false;
  if (left && !readVarint(rp, re, run)) return Errc::kCorruptEntropy;
  forEachRow(plan, [&](std::size_t band, std::size_t offset, std::size_t length) {
    if (!left || bad) return;
    std::size_t x = 0;
    while (run < length - x) {
      x += std::size_t(run);
      std::uint64_t m1;
      if (!readVarint(mp, me, m1) || m1 >= maxMagnitude) {
        bad = true;
        return;
      }
      const bool negative = (std::to_integer<unsigned>(signs[std::size_t(k >> 3)]) >> (k & 7)) & 1u;
      coef[offset + x] = value(m1 + 1, negative, band);
      ++x;
      ++k;
      if (--left == 0) return;
      if (!readVarint(rp, re, run)) {
        bad = true;
        return;
      }
    }
    run -= length - x;
  });
  if (bad || left || rp != re || mp != me) return Errc::kCorruptEntropy;
  return {};
}

// ---------------------------------------------------------------------------
// zstd: the shared frame rules (zstd_frame.h).

void zstdCompress(std::span<const std::uint8_t> content, int level, std::vector<std::byte>& out) {
  compressFrame(std::as_bytes(content), level, out, "wavelet");
}

// ---------------------------------------------------------------------------
// Per-thread decoder scratch. Every size is a function of the brick shape (or a
// header count already checked against it), never of an unchecked payload field.

struct DecodeScratch {
  std::vector<std::uint8_t> content;
  std::vector<float> coefF;
  std::vector<std::int32_t> coef32;
  std::vector<std::int64_t> coef64;
  TransformScratch<float> rowsF;
  TransformScratch<std::int32_t> rows32;
  TransformScratch<std::int64_t> rows64;
};

DecodeScratch& threadScratch() {
  thread_local DecodeScratch scratch;
  return scratch;
}

template <typename T>
std::span<T> sized(std::vector<T>& v, std::size_t n) {
  if (v.size() < n) v.resize(n);
  return {v.data(), n};
}

// ---------------------------------------------------------------------------
// The order-preserving map of f32 bit patterns onto integers (lossless f32):
// +0 -> 0, larger positive patterns up, -0 -> -1, larger negative patterns down.

inline std::int64_t orderedFromBits(std::uint32_t u) {
  return (u & 0x80000000u) ? -std::int64_t(u & 0x7FFFFFFFu) - 1 : std::int64_t(u);
}
inline std::uint32_t bitsFromOrdered(std::int64_t v) {
  v = std::clamp<std::int64_t>(v, -(std::int64_t{1} << 31), (std::int64_t{1} << 31) - 1);
  return v >= 0 ? std::uint32_t(v) : (std::uint32_t(-(v + 1)) | 0x80000000u);
}

// ---------------------------------------------------------------------------
// Reconstruction shared by the decoder and the encoder's own check, so that the
// check sees exactly what a decoder produces.

/// Inverse-transforms `coef` (lossy, modified in place) and writes the brick.
template <typename T>
void finishLossy(const WaveletPlan& plan, float* coef, std::span<std::byte> out,
                 TransformScratch<float>& rows) {
  inverse97(coef, plan, rows);
  const std::size_t n = out.size() / sizeof(T);
  if constexpr (std::is_same_v<T, float>) {
    std::memcpy(out.data(), coef, n * sizeof(float));
  } else {
    T* dst = reinterpret_cast<T*>(out.data());
    for (std::size_t i = 0; i < n; ++i) dst[i] = roundToInteger<T>(coef[i]);
  }
}

/// Voxel `v` moved by k correction steps (FORMAT.md "wavelet", "Corrections"):
/// integers add k * step in 64-bit arithmetic and clamp to the type; f32 adds in
/// binary64, clamps to +-FLT_MAX and rounds to binary32 (a NaN stays NaN).
template <typename T>
inline T correctedVoxel(T v, std::int64_t k, float step) {
  if constexpr (std::is_same_v<T, float>) {
    constexpr double kMax = std::numeric_limits<float>::max();
    double t = double(v) + double(k) * double(step);
    if (t > kMax) t = kMax;
    if (t < -kMax) t = -kMax;
    return float(t);
  } else {
    return T(std::clamp<std::int64_t>(std::int64_t(v) + k * std::int64_t(step),
                                      std::int64_t(std::numeric_limits<T>::lowest()),
                                      std::int64_t(std::numeric_limits<T>::max())));
  }
}

/// Applies `count` corrections from `stream` (exactly its bytes) to the brick.
template <typename T>
std::error_code applyCorrections(std::span<const std::uint8_t> stream, std::uint64_t count,
                                 float step, std::span<std::byte> out) {
  const std::size_t n = out.size() / sizeof(T);
  const std::uint8_t* p = stream.data();
  const std::uint8_t* end = p + stream.size();
  std::uint64_t position = 0;
  for (std::uint64_t e = 0; e < count; ++e) {
    std::uint64_t gap, zk;
    if (!readVarint(p, end, gap) || gap >= n || position + gap >= n) return Errc::kCorruptEntropy;
    if (!readVarint(p, end, zk) || zk == 0 || zk > 2 * kMaxCorrection) return Errc::kCorruptEntropy;
    position += gap;
    storeVoxel(out, position, correctedVoxel(loadVoxel<T>(out, position), unzigzag(zk), step));
    ++position;
  }
  if (p != end) return Errc::kCorruptEntropy;
  return {};
}

// ---------------------------------------------------------------------------
// The header (FORMAT.md "wavelet", "Header").

struct Header {
  Kind kind = Kind::kStored;
  int levels = 0;
  float step = 0;
  std::int8_t reconOffset = 0;
  std::uint64_t count = 0;  // nonzero coefficients
  std::uint64_t runsBytes = 0, magsBytes = 0;
  std::uint64_t corrections = 0;
  float correctionStep = 0;
  std::uint64_t correctionBytes = 0;
  std::uint64_t exceptions = 0;
  std::uint64_t exceptionBytes = 0;

  std::uint64_t contentBytes() const {
    return runsBytes + magsBytes + correctionBytes + exceptionBytes;
  }
};

void writePrologue(ByteWriter& w, Kind kind, const BrickShape& shape) {
  w.u8(std::uint8_t(kind));
  w.u8(std::uint8_t(shape.type));
  w.varint(shape.nx);
  w.varint(shape.ny);
  w.varint(shape.nz);
}

void writeCodedHeader(ByteWriter& w, const BrickShape& shape, const Header& h) {
  writePrologue(w, h.kind, shape);
  w.u8(std::uint8_t(h.levels));
  if (h.kind == Kind::kLossy) {
    w.f32(h.step);
    w.u8(std::uint8_t(h.reconOffset));
  }
  w.varint(h.count);
  w.varint(h.runsBytes);
  w.varint(h.magsBytes);
  w.varint(h.corrections);
  if (h.corrections) {
    w.f32(h.correctionStep);
    w.varint(h.correctionBytes);
  }
  w.varint(h.exceptions);
  if (h.exceptions) w.varint(h.exceptionBytes);
}

// Header parsing maps "ran out of bytes" to kTruncatedPayload and any invalid
// value to kBadPayloadHeader; the shape fields to kSizeMismatch.
#define VS_READ_VARINT(reader, var)                                   \
  do {                                                                \
    const ReadStatus s_ = (reader).varint(var);                       \
    if (s_ == ReadStatus::kTruncated) return Errc::kTruncatedPayload; \
    if (s_ == ReadStatus::kMalformed) return Errc::kBadPayloadHeader; \
  } while (0)

std::error_code readCodedHeader(ByteReader& r, const BrickShape& shape, Kind kind, Header& h) {
  const std::uint64_t n = shape.voxelCount();
  const std::size_t w = bytesPerVoxel(shape.type);
  h.kind = kind;
  std::uint8_t levels;
  if (!r.u8(levels)) return Errc::kTruncatedPayload;
  if (levels > maxUsefulLevels({shape.nx, shape.ny, shape.nz})) return Errc::kBadPayloadHeader;
  h.levels = levels;
  if (kind == Kind::kLossy) {
    if (!r.scalar(h.step)) return Errc::kTruncatedPayload;
    if (!std::isfinite(h.step) || !(h.step > 0)) return Errc::kBadPayloadHeader;
    std::uint8_t offset;
    if (!r.u8(offset)) return Errc::kTruncatedPayload;
    h.reconOffset = std::int8_t(offset);
  }
  VS_READ_VARINT(r, h.count);
  VS_READ_VARINT(r, h.runsBytes);
  VS_READ_VARINT(r, h.magsBytes);
  if (h.count > n) return Errc::kBadPayloadHeader;
  const std::uint64_t maxMag = kind == Kind::kLossy            ? kMaxLossyMagnitude
                               : shape.type == VoxelType::kF32 ? kMaxLosslessMagnitude64
                                                               : kMaxLosslessMagnitude32;
  if (h.runsBytes < h.count || h.runsBytes > h.count * varintBytes(n))
    return Errc::kBadPayloadHeader;
  if (h.magsBytes < h.count || h.magsBytes > h.count * varintBytes(maxMag - 1))
    return Errc::kBadPayloadHeader;
  VS_READ_VARINT(r, h.corrections);
  if (h.corrections > n || (h.corrections && kind != Kind::kLossy)) return Errc::kBadPayloadHeader;
  if (h.corrections) {
    if (!r.scalar(h.correctionStep)) return Errc::kTruncatedPayload;
    if (!std::isfinite(h.correctionStep) || !(h.correctionStep > 0)) return Errc::kBadPayloadHeader;
    if (shape.type != VoxelType::kF32 && (h.correctionStep != std::floor(h.correctionStep) ||
                                          h.correctionStep > kMaxIntegerCorrectionStep))
      return Errc::kBadPayloadHeader;
    VS_READ_VARINT(r, h.correctionBytes);
    if (h.correctionBytes < 2 * h.corrections ||
        h.correctionBytes > h.corrections * (varintBytes(n) + varintBytes(2 * kMaxCorrection)))
      return Errc::kBadPayloadHeader;
  }
  VS_READ_VARINT(r, h.exceptions);
  if (h.exceptions > n) return Errc::kBadPayloadHeader;
  if (h.exceptions) {
    VS_READ_VARINT(r, h.exceptionBytes);
    if (h.exceptionBytes < h.exceptions * (1 + w) ||
        h.exceptionBytes > h.exceptions * (varintBytes(n) + w))
      return Errc::kBadPayloadHeader;
  }
  if (h.contentBytes() > contentCap(n)) return Errc::kLimitExceeded;
  return {};
}

// ---------------------------------------------------------------------------
// Decoding.

template <typename T>
std::error_code decodeCoded(const BrickShape& shape, const Header& h, ByteReader& r,
                            std::span<std::byte> out) {
  const std::size_t n = shape.voxelCount();
  // Signs, then the frame (or nothing when the content is empty).
  std::span<const std::byte> signs;
  if (!r.take(std::size_t((h.count + 7) / 8), signs)) return Errc::kTruncatedPayload;
  if ((h.count & 7) && (std::to_integer<unsigned>(signs.back()) >> (h.count & 7)))
    return Errc::kCorruptEntropy;  // padding bits of the last sign byte must be 0
  DecodeScratch& scratch = threadScratch();
  const std::uint64_t contentBytes = h.contentBytes();
  std::span<const std::byte> frame;
  r.take(r.remaining(), frame);
  if (contentBytes == 0) {
    if (!frame.empty()) return Errc::kTrailingBytes;
  } else {
    if (frame.empty()) return Errc::kTruncatedPayload;
    const std::span<std::uint8_t> content = sized(scratch.content, std::size_t(contentBytes));
    if (const std::error_code ec = decompressFrame(frame, std::as_writable_bytes(content)))
      return ec;
  }
  const std::uint8_t* c = scratch.content.data();
  const std::span<const std::uint8_t> runs(c, std::size_t(h.runsBytes));
  const std::span<const std::uint8_t> mags(c + h.runsBytes, std::size_t(h.magsBytes));
  const std::span<const std::uint8_t> corrections(c + h.runsBytes + h.magsBytes,
                                                  std::size_t(h.correctionBytes));
  const std::span<const std::uint8_t> exceptions(c + h.runsBytes + h.magsBytes + h.correctionBytes,
                                                 std::size_t(h.exceptionBytes));

  const WaveletPlan plan = makeWaveletPlan({shape.nx, shape.ny, shape.nz}, h.levels);
  if (h.kind == Kind::kLossy) {
    const std::span<float> coef = sized(scratch.coefF, n);
    const float rho = float(h.reconOffset) / 256.0f;
    const std::vector<float> steps = bandSteps(plan, h.step);
    if (const std::error_code ec =
            parseTokens(plan, runs, mags, signs, h.count, kMaxLossyMagnitude, coef.data(), n,
                        [rho, &steps](std::uint64_t m, bool negative, std::size_t band) {
                          return dequantise(std::int32_t(m), negative, rho, steps[band]);
                        }))
      return ec;
    finishLossy<T>(plan, coef.data(), out, scratch.rowsF);
    if (const std::error_code ec =
            applyCorrections<T>(corrections, h.corrections, h.correctionStep, out))
      return ec;
  } else if constexpr (std::is_same_v<T, float>) {
    const std::span<std::int64_t> coef = sized(scratch.coef64, n);
    if (const std::error_code ec =
            parseTokens(plan, runs, mags, signs, h.count, kMaxLosslessMagnitude64, coef.data(), n,
                        [](std::uint64_t m, bool negative, std::size_t) {
                          return negative ? -std::int64_t(m) : std::int64_t(m);
                        }))
      return ec;
    inverseTransform(coef.data(), plan, inverse53Rows<std::int64_t>, scratch.rows64);
    for (std::size_t i = 0; i < n; ++i)
      storeVoxel(out, i, std::bit_cast<float>(bitsFromOrdered(coef[i])));
  } else {
    const std::span<std::int32_t> coef = sized(scratch.coef32, n);
    if (const std::error_code ec =
            parseTokens(plan, runs, mags, signs, h.count, kMaxLosslessMagnitude32, coef.data(), n,
                        [](std::uint64_t m, bool negative, std::size_t) {
                          return negative ? -std::int32_t(m) : std::int32_t(m);
                        }))
      return ec;
    inverseTransform(coef.data(), plan, inverse53Rows<std::int32_t>, scratch.rows32);
    T* dst = reinterpret_cast<T*>(out.data());
    for (std::size_t i = 0; i < n; ++i)
      dst[i] = T(std::clamp<std::int32_t>(coef[i], std::numeric_limits<T>::lowest(),
                                          std::numeric_limits<T>::max()));
  }
  return applyExceptions(exceptions, h.exceptions, sizeof(T), out);
}

/// Kind 4 after the prologue (FORMAT.md "wavelet", "Kind 4"): every header
/// field is checked, then the stream sizes against the payload, before the
/// coefficients are decoded straight from the payload (no scratch beyond the
/// coefficient array).
template <typename T>
std::error_code decodeOctreeKind(const BrickShape& shape, ByteReader& r, std::span<std::byte> out) {
  const std::uint64_t n = shape.voxelCount();
  const std::size_t w = bytesPerVoxel(shape.type);
  std::uint8_t levels, offset, top;
  float step, correctionStep = 0;
  std::uint64_t codedBytes, corrections, correctionBytes = 0, exceptions, exceptionBytes = 0;
  if (!r.u8(levels)) return Errc::kTruncatedPayload;
  if (levels > maxUsefulLevels({shape.nx, shape.ny, shape.nz})) return Errc::kBadPayloadHeader;
  if (!r.scalar(step)) return Errc::kTruncatedPayload;
  if (!std::isfinite(step) || !(step > 0)) return Errc::kBadPayloadHeader;
  if (!r.u8(offset) || !r.u8(top)) return Errc::kTruncatedPayload;
  if (top > kMaxOctreeWidth) return Errc::kBadPayloadHeader;
  VS_READ_VARINT(r, codedBytes);
  // An encoder's stream is empty exactly when every coefficient is 0, and is
  // at least the five bytes every range-coder stream has otherwise.
  if ((top == 0) != (codedBytes == 0) || (top > 0 && codedBytes < 5))
    return Errc::kBadPayloadHeader;
  VS_READ_VARINT(r, corrections);
  if (corrections > n) return Errc::kBadPayloadHeader;
  if (corrections) {
    if (!r.scalar(correctionStep)) return Errc::kTruncatedPayload;
    if (!std::isfinite(correctionStep) || !(correctionStep > 0)) return Errc::kBadPayloadHeader;
    if (shape.type != VoxelType::kF32 && (correctionStep != std::floor(correctionStep) ||
                                          correctionStep > kMaxIntegerCorrectionStep))
      return Errc::kBadPayloadHeader;
    VS_READ_VARINT(r, correctionBytes);
    if (correctionBytes < 2 * corrections ||
        correctionBytes > corrections * (varintBytes(n) + varintBytes(2 * kMaxCorrection)))
      return Errc::kBadPayloadHeader;
  }
  VS_READ_VARINT(r, exceptions);
  if (exceptions > n) return Errc::kBadPayloadHeader;
  if (exceptions) {
    VS_READ_VARINT(r, exceptionBytes);
    if (exceptionBytes < exceptions * (1 + w) || exceptionBytes > exceptions * (varintBytes(n) + w))
      return Errc::kBadPayloadHeader;
  }
  if (codedBytes > contentCap(n)) return Errc::kLimitExceeded;
  const std::uint64_t body = codedBytes + correctionBytes + exceptionBytes;
  if (r.remaining() < body) return Errc::kTruncatedPayload;
  if (r.remaining() > body) return Errc::kTrailingBytes;
  std::span<const std::byte> coded, correctionStream, exceptionStream;
  r.take(std::size_t(codedBytes), coded);
  r.take(std::size_t(correctionBytes), correctionStream);
  r.take(std::size_t(exceptionBytes), exceptionStream);

  DecodeScratch& scratch = threadScratch();
  const std::span<float> coef = sized(scratch.coefF, std::size_t(n));
  std::fill(coef.begin(), coef.end(), 0.0f);
  const WaveletPlan plan = makeWaveletPlan({shape.nx, shape.ny, shape.nz}, levels);
  if (top > 0) {
    const float rho = float(std::int8_t(offset)) / 256.0f;
    const std::vector<float> steps = bandSteps(plan, step);
    float* c = coef.data();
    const bool exact =
        decodeOctree(plan, top, reinterpret_cast<const std::uint8_t*>(coded.data()), coded.size(),
                     [&](std::size_t band, std::size_t i, std::uint32_t m, bool negative) {
                       c[i] = dequantise(std::int32_t(m), negative, rho, steps[band]);
                     });
    if (!exact) return Errc::kCorruptEntropy;
  }
  finishLossy<T>(plan, coef.data(), out, scratch.rowsF);
  auto asU8 = [](std::span<const std::byte> b) {
    return std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(b.data()), b.size());
  };
  if (const std::error_code ec =
          applyCorrections<T>(asU8(correctionStream), corrections, correctionStep, out))
    return ec;
  return applyExceptions(asU8(exceptionStream), exceptions, sizeof(T), out);
}

std::error_code decodePayload(const BrickShape& shape, std::span<const std::byte> payload,
                              std::span<std::byte> out) {
  if (out.size() != shape.byteSize()) return Errc::kSizeMismatch;
  ByteReader r(payload);
  std::uint8_t kindByte, typeByte;
  if (!r.u8(kindByte)) return Errc::kTruncatedPayload;
  if (kindByte > std::uint8_t(Kind::kOctree)) return Errc::kBadPayloadHeader;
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
  if (kind == Kind::kOctree)
    return visitVoxelType(shape.type,
                          [&]<typename T>() { return decodeOctreeKind<T>(shape, r, out); });
  Header h;
  if (const std::error_code ec = readCodedHeader(r, shape, kind, h)) return ec;
  return visitVoxelType(shape.type, [&]<typename T>() { return decodeCoded<T>(shape, h, r, out); });
}

#undef VS_READ_VARINT

// ---------------------------------------------------------------------------
// Encoding.

/// One complete candidate encoding of a coded kind.
struct Candidate {
  Header header;
  TokenStreams tokens;          // kinds 2 and 3
  std::vector<std::int32_t> q;  // kind 4: the quantised coefficients
  std::vector<std::uint8_t> corrections;
  ExceptionList exceptions;

  std::vector<std::uint8_t> content() const {
    std::vector<std::uint8_t> c;
    c.reserve(std::size_t(header.contentBytes()));
    c.insert(c.end(), tokens.runs.begin(), tokens.runs.end());
    c.insert(c.end(), tokens.mags.begin(), tokens.mags.end());
    c.insert(c.end(), corrections.begin(), corrections.end());
    exceptions.serialize(c);
    return c;
  }
};

/// Kind 4 (FORMAT.md "wavelet", "Kind 4"): the header, then the range-coded
/// octree stream, the corrections and the exceptions, none compressed further.
std::vector<std::byte> serializeOctree(const BrickShape& shape, const Candidate& cand) {
  const Header& h = cand.header;
  const WaveletPlan plan = makeWaveletPlan({shape.nx, shape.ny, shape.nz}, h.levels);
  std::vector<std::uint8_t> coded;
  const int top = encodeOctree(plan, cand.q.data(), coded);
  std::vector<std::uint8_t> exceptionBytes;
  cand.exceptions.serialize(exceptionBytes);
  const std::uint64_t corrections = h.corrections;
  std::vector<std::byte> out;
  out.reserve(24 + coded.size() + cand.corrections.size() + exceptionBytes.size());
  ByteWriter w(out);
  writePrologue(w, Kind::kOctree, shape);
  w.u8(std::uint8_t(h.levels));
  w.f32(h.step);
  w.u8(std::uint8_t(h.reconOffset));
  w.u8(std::uint8_t(top));
  w.varint(coded.size());
  w.varint(corrections);
  if (corrections) {
    w.f32(h.correctionStep);
    w.varint(cand.corrections.size());
  }
  w.varint(cand.exceptions.size());
  if (cand.exceptions.size()) w.varint(exceptionBytes.size());
  w.bytes(coded.data(), coded.size());
  w.bytes(cand.corrections.data(), cand.corrections.size());
  w.bytes(exceptionBytes.data(), exceptionBytes.size());
  return out;
}

/// Fills in the header's stream sizes and serializes the candidate.
std::vector<std::byte> serialize(const BrickShape& shape, Candidate& cand, int zstdLevel) {
  if (cand.header.kind == Kind::kOctree) return serializeOctree(shape, cand);
  Header& h = cand.header;
  h.count = cand.tokens.count;
  h.runsBytes = cand.tokens.runs.size();
  h.magsBytes = cand.tokens.mags.size();
  h.correctionBytes = cand.corrections.size();
  h.exceptions = cand.exceptions.size();
  std::vector<std::uint8_t> exceptionBytes;
  cand.exceptions.serialize(exceptionBytes);
  h.exceptionBytes = exceptionBytes.size();
  std::vector<std::byte> out;
  ByteWriter w(out);
  writeCodedHeader(w, shape, h);
  w.bytes(cand.tokens.signs.data(), cand.tokens.signs.size());
  if (h.contentBytes() > 0) zstdCompress(cand.content(), zstdLevel, out);
  return out;
}

std::vector<std::byte> storedPayload(const BrickShape& shape, std::span<const std::byte> voxels) {
  std::vector<std::byte> out;
  ByteWriter w(out);
  writePrologue(w, Kind::kStored, shape);
  w.bytes(voxels.data(), voxels.size());
  return out;
}

std::vector<std::byte> constantPayload(const BrickShape& shape, std::span<const std::byte> voxels) {
  std::vector<std::byte> out;
  ByteWriter w(out);
  writePrologue(w, Kind::kConstant, shape);
  w.bytes(voxels.data(), bytesPerVoxel(shape.type));
  return out;
}

/// True if every coefficient's magnitude is at most `limit` (what a decoder
/// accepts). CDF 5/3 coefficients of 16-bit data stay below 2^19 and of the
/// ordered f32 patterns below 2^35, so this holds; it is checked all the same.
template <typename I>
bool withinMagnitude(const std::vector<I>& coef, std::uint64_t limit) {
  for (const I v : coef)
    if ((v < 0 ? std::uint64_t(-std::int64_t(v)) : std::uint64_t(v)) > limit) return false;
  return true;
}

/// Lossless candidate (integer CDF 5/3), or nullopt when its content exceeds the cap.
template <typename T>
std::optional<std::vector<std::byte>> encodeLossless(const BrickShape& shape,
                                                     std::span<const std::byte> voxels,
                                                     int levels) {
  const std::size_t n = shape.voxelCount();
  const WaveletPlan plan = makeWaveletPlan({shape.nx, shape.ny, shape.nz}, levels);
  Candidate cand;
  cand.header.kind = Kind::kLossless;
  cand.header.levels = levels;
  if constexpr (std::is_same_v<T, float>) {
    std::vector<std::int64_t> coef(n);
    for (std::size_t i = 0; i < n; ++i)
      coef[i] = orderedFromBits(std::bit_cast<std::uint32_t>(loadVoxel<float>(voxels, i)));
    TransformScratch<std::int64_t> rows;
    forwardTransform(coef.data(), plan, forward53Rows<std::int64_t>, rows);
    if (!withinMagnitude(coef, kMaxLosslessMagnitude64)) return std::nullopt;
    tokenize(plan, coef.data(), cand.tokens);
  } else {
    std::vector<std::int32_t> coef(n);
    for (std::size_t i = 0; i < n; ++i) coef[i] = std::int32_t(loadVoxel<T>(voxels, i));
    TransformScratch<std::int32_t> rows;
    forwardTransform(coef.data(), plan, forward53Rows<std::int32_t>, rows);
    if (!withinMagnitude(coef, kMaxLosslessMagnitude32)) return std::nullopt;
    tokenize(plan, coef.data(), cand.tokens);
  }
  if (cand.tokens.runs.size() + cand.tokens.mags.size() > contentCap(n)) return std::nullopt;
  return serialize(shape, cand, kZstdLevel);
}

/// The lossy encoder for one brick of type T.
template <typename T>
class LossyEncoder {
 public:
  LossyEncoder(const BrickShape& shape, std::span<const std::byte> voxels, int levels)
      : shape_(shape),
        voxels_(voxels),
        n_(shape.voxelCount()),
        plan_(makeWaveletPlan({shape.nx, shape.ny, shape.nz}, levels)),
        original_(n_),
        finite_(n_, 1),
        coef_(n_),
        work_(n_),
        q_(n_),
        decoded_(shape.byteSize()) {
    // Non-finite voxels (f32 only) are replaced by the last finite voxel before
    // them in voxel order (the first finite voxel for a leading run), which keeps
    // the transform smooth there; the exception list restores their bits.
    double fill = 0;
    bool haveFill = false;
    for (std::size_t i = 0; i < n_; ++i) {
      const double v = double(loadVoxel<T>(voxels, i));
      original_[i] = v;
      if (!std::isfinite(v)) {
        finite_[i] = 0;
        ++nonFinite_;
      } else if (!haveFill) {
        fill = v;
        haveFill = true;
      }
      maxMagnitude_ = std::max(maxMagnitude_, std::isfinite(v) ? std::fabs(v) : 0.0);
    }
    float last = float(fill);
    std::vector<float> input(n_);
    for (std::size_t i = 0; i < n_; ++i) {
      if (finite_[i]) last = float(original_[i]);
      input[i] = last;
    }
    for (std::size_t i = 0; i < n_; ++i) {
      if (finite_[i]) {
        minValue_ = std::min(minValue_, original_[i]);
        maxValue_ = std::max(maxValue_, original_[i]);
      }
    }
    coef_ = input;
    forward97(coef_.data(), plan_, rows_);
  }

  /// False if the lossy path cannot be used (the transform could overflow).
  bool usable() const { return maxMagnitude_ < double(kMaxLossyMagnitudeValue); }
  std::size_t finiteCount() const { return n_ - nonFinite_; }
  double range() const { return finiteCount() ? maxValue_ - minValue_ : 0.0; }

  /// Quantises with `step` and reconstructs into decoded_ exactly as a decoder
  /// would (before corrections and exceptions). Returns the squared error sum
  /// over finite voxels.
  double quantise(float step) {
    const std::vector<float> steps = bandSteps(plan_, step);
    // Binary32 throughout so the loops vectorise; the quantiser is the
    // encoder's choice (a decoder only dequantises), so its rounding is free.
    constexpr float kMaxMagnitude = float(kMaxLossyMagnitude);
    constexpr float kFixedPoint = 65536.0f;
    std::int64_t fractionSum = 0;  // sum over nonzero q of (|c| / step - |q|) * 2^16
    std::int64_t nonzero = 0;
    forEachRow(plan_, [&](std::size_t band, std::size_t offset, std::size_t length) {
      const float inv = 1.0f / steps[band];
      const float* c = coef_.data() + offset;
      std::int32_t* q = q_.data() + offset;
      std::int32_t rowFraction = 0, rowNonzero = 0;
      for (std::size_t i = 0; i < length; ++i) {
        float a = (c[i] < 0 ? -c[i] : c[i]) * inv;
        a = a < kMaxMagnitude ? a : kMaxMagnitude;
        const std::int32_t m = std::int32_t(a + float(kDeadZoneRounding));  // a >= 0: floor
        q[i] = c[i] < 0 ? -m : m;
        const bool nz = m != 0;
        rowFraction += nz ? std::int32_t((a - float(m)) * kFixedPoint) : 0;
        rowNonzero += nz;
      }
      fractionSum += rowFraction;
      nonzero += rowNonzero;
    });
    // The reconstruction offset is the mean position of the coefficients inside
    // their bins (the centroid), in 1/256 of a step.
    const double rho = nonzero ? double(fractionSum) / double(kFixedPoint) / double(nonzero) : 0.0;
    reconOffset_ = std::int8_t(std::clamp(std::lround(rho * 256.0), -128l, 127l));
    const float rhoF = float(reconOffset_) / 256.0f;
    forEachRow(plan_, [&](std::size_t band, std::size_t offset, std::size_t length) {
      const float bandStep = steps[band];
      const std::int32_t* q = q_.data() + offset;
      float* out = work_.data() + offset;
      for (std::size_t i = 0; i < length; ++i) {
        const std::int32_t v = q[i];
        const float c = dequantise(v < 0 ? -v : v, v < 0, rhoF, bandStep);
        out[i] = v == 0 ? 0.0f : c;
      }
    });
    finishLossy<T>(plan_, work_.data(), decoded_, rowsInverse_);
    step_ = step;
    double sum = 0;
    for (std::size_t i = 0; i < n_; ++i) {
      if (!finite_[i]) continue;
      const double d = double(loadVoxel<T>(decoded_, i)) - original_[i];
      sum += d * d;
    }
    return sum;
  }

  /// The squared error sum of the last quantise() over the finite voxels of the
  /// box [origin, origin + size) (x, y, z; inside the brick).
  double squaredError(const std::array<std::uint32_t, 3>& origin,
                      const std::array<std::uint32_t, 3>& size) const {
    double sum = 0;
    for (std::uint32_t z = 0; z < size[2]; ++z)
      for (std::uint32_t y = 0; y < size[1]; ++y) {
        const std::size_t row =
            ((std::size_t(origin[2]) + z) * shape_.ny + origin[1] + y) * shape_.nx + origin[0];
        for (std::uint32_t x = 0; x < size[0]; ++x) {
          if (!finite_[row + x]) continue;
          const double d = double(loadVoxel<T>(decoded_, row + x)) - original_[row + x];
          sum += d * d;
        }
      }
    return sum;
  }

  /// The candidate for the last quantise(), with corrections (when
  /// `maxError` is set) and exceptions for the non-finite voxels.
  Candidate candidate(std::optional<double> maxError, bool octree) const {
    Candidate cand;
    cand.header.kind = octree ? Kind::kOctree : Kind::kLossy;
    cand.header.levels = plan_.levels;
    cand.header.step = step_;
    cand.header.reconOffset = reconOffset_;
    if (octree) {
      cand.q = q_;
    } else {
      tokenize(plan_, q_.data(), cand.tokens);
    }
    // The correction step: 2E for f32 (the largest binary32 not above it, and
    // 0, meaning none, if it underflows), 2 floor(E) + 1 for integers, within
    // the range the header allows; every correction is verified below anyway.
    float correctionStep = 0;
    if (maxError) {
      if constexpr (std::is_same_v<T, float>) {
        const double twice = std::min(2 * *maxError, double(std::numeric_limits<float>::max()));
        correctionStep = float(twice);
        if (double(correctionStep) > twice) correctionStep = std::nextafter(correctionStep, 0.0f);
      } else {
        correctionStep =
            float(std::min(2 * std::floor(*maxError) + 1, double(kMaxIntegerCorrectionStep)));
      }
    }
    std::int64_t previous = -1;
    for (std::size_t i = 0; i < n_; ++i) {
      if (!finite_[i]) {
        cand.exceptions.add(std::uint32_t(i), voxels_.data() + i * sizeof(T), sizeof(T));
        continue;
      }
      if (!maxError) continue;
      const T dec = loadVoxel<T>(decoded_, i);
      const double err = original_[i] - double(dec);
      if (std::fabs(err) <= *maxError) continue;
      // A correction of k steps, verified with the decoder's arithmetic; a voxel
      // it cannot bring within the bound goes to the exception list.
      const double k = std::round(err / double(correctionStep));
      bool corrected = false;
      if (correctionStep > 0 && std::fabs(k) >= 1 && std::fabs(k) <= double(kMaxCorrection)) {
        const T fixed = correctedVoxel(dec, std::int64_t(k), correctionStep);
        if (std::fabs(original_[i] - double(fixed)) <= *maxError) {
          appendVarint(cand.corrections, std::uint64_t(std::int64_t(i) - previous - 1));
          appendVarint(cand.corrections, zigzag(std::int64_t(k)));
          ++cand.header.corrections;
          previous = std::int64_t(i);
          corrected = true;
        }
      }
      if (!corrected)
        cand.exceptions.add(std::uint32_t(i), voxels_.data() + i * sizeof(T), sizeof(T));
    }
    if (cand.header.corrections) cand.header.correctionStep = correctionStep;
    return cand;
  }

 private:
  BrickShape shape_;
  std::span<const std::byte> voxels_;
  std::size_t n_;
  WaveletPlan plan_;
  std::vector<double> original_;
  std::vector<std::uint8_t> finite_;
  std::size_t nonFinite_ = 0;
  double maxMagnitude_ = 0;
  double minValue_ = std::numeric_limits<double>::infinity();
  double maxValue_ = -std::numeric_limits<double>::infinity();
  std::vector<float> coef_, work_;
  std::vector<std::int32_t> q_;
  std::vector<std::byte> decoded_;
  TransformScratch<float> rows_, rowsInverse_;
  float step_ = 1;
  std::int8_t reconOffset_ = 0;
};

/// A quantiser step the header can carry: binary32, finite and positive.
float clampStep(double step) {
  return float(std::clamp(step, double(std::numeric_limits<float>::min()),
                          double(std::numeric_limits<float>::max())));
}

/// Smallest of the payloads (the first of equal sizes, so the choice is deterministic).
void keepSmaller(std::optional<std::vector<std::byte>>& best, std::vector<std::byte> payload) {
  if (!best || payload.size() < best->size()) best = std::move(payload);
}

template <typename T>
std::vector<std::byte> encodeBrick(const Settings& settings, const BrickShape& shape,
                                   std::span<const std::byte> voxels) {
  if (shape.voxelCount() == 0) return storedPayload(shape, voxels);
  if (bitwiseConstant(shape, voxels)) return constantPayload(shape, voxels);
  const int levels = levelsFor(settings, {shape.nx, shape.ny, shape.nz});
  const std::size_t n = shape.voxelCount();
  std::optional<std::vector<std::byte>> best;
  keepSmaller(best, storedPayload(shape, voxels));

  const bool integer = !std::is_same_v<T, float>;
  bool wantLossless =
      settings.mode == Settings::Mode::kLossless ||
      (settings.mode == Settings::Mode::kMaxError && integer && std::floor(settings.maxError) < 1);
  if (!wantLossless) {
    LossyEncoder<T> enc(shape, voxels, levels);
    if (!enc.usable()) {
      wantLossless = true;
    } else if (settings.mode == Settings::Mode::kMaxError) {
      // Tolerance before the decoder's rounding: an integer voxel within
      // floor(E) + 1/2 rounds to within floor(E).
      const double e = settings.maxError;
      const double tolerance = integer ? std::floor(e) + 0.5 : e;
      // Walk the step grid from kFirstStepFactor towards smaller payloads (sized
      // with the fast zstd level) until the size grows again.
      std::optional<Candidate> bestCand;
      std::size_t bestSize = 0;
      auto trial = [&](int k) {
        double factor = kFirstStepFactor;  // kStepGrid^k by repeated IEEE products
        for (int i = 0; i < k; ++i) factor *= kStepGrid;
        for (int i = 0; i > k; --i) factor /= kStepGrid;
        enc.quantise(clampStep(tolerance * factor));
        Candidate cand = enc.candidate(e, settings.octree);
        const std::size_t size = serialize(shape, cand, kTrialZstdLevel).size();
        const bool better = !bestCand || size < bestSize;
        if (better) {
          bestCand = std::move(cand);
          bestSize = size;
        }
        return better;
      };
      trial(0);
      int direction = trial(1) ? 1 : -1;
      for (int k = direction > 0 ? 2 : -1; k >= kMinStepIndex && k <= kMaxStepIndex; k += direction)
        if (!trial(k)) break;
      if (bestCand && bestCand->header.contentBytes() <= contentCap(n)) {
        keepSmaller(best, serialize(shape, *bestCand, kZstdLevel));
        if (best->size() > shape.byteSize() / 2) wantLossless = true;
      }
    } else if (settings.mode == Settings::Mode::kStep) {
      // One step for every brick (the volume's quantiser): no search.
      enc.quantise(clampStep(settings.step));
      Candidate cand = enc.candidate(std::nullopt, settings.octree);
      if (cand.header.contentBytes() <= contentCap(n))
        keepSmaller(best, serialize(shape, cand, kZstdLevel));
    } else {
      // psnr: the largest step whose brick PSNR reaches the target.
      const double range = settings.range ? *settings.range : enc.range();
      const double targetRmse = range * std::pow(10.0, -settings.psnr / 20.0);
      const double targetSum = targetRmse * targetRmse * double(enc.finiteCount());
      std::optional<float> good;  // the largest step found that reaches the target
      if (targetRmse > 0 && enc.finiteCount() > 0) {
        // Bracket around the uniform quantiser's step for that RMSE.
        double lo = targetRmse * std::sqrt(12.0) / 4, hi = targetRmse * std::sqrt(12.0) * 8;
        if (enc.quantise(clampStep(hi)) <= targetSum) {
          good = clampStep(hi);
        } else {
          bool reached = enc.quantise(clampStep(lo)) <= targetSum;
          for (int tries = 0; tries < 3 && !reached; ++tries) {
            hi = lo;
            lo /= 8;
            reached = enc.quantise(clampStep(lo)) <= targetSum;
          }
          if (reached) {
            good = clampStep(lo);
            for (int i = 0; i < kPsnrBisections; ++i) {
              const double mid = std::sqrt(lo * hi);
              if (enc.quantise(clampStep(mid)) <= targetSum) {
                lo = mid;
                good = clampStep(mid);
              } else {
                hi = mid;
              }
            }
          }
        }
      }
      if (good) {
        enc.quantise(*good);
        Candidate cand = enc.candidate(std::nullopt, settings.octree);
        if (cand.header.contentBytes() <= contentCap(n))
          keepSmaller(best, serialize(shape, cand, kZstdLevel));
      } else {
        wantLossless = true;  // target unreachable lossily (or a zero target RMSE)
      }
    }
  }
  if (wantLossless)
    if (auto lossless = encodeLossless<T>(shape, voxels, levels)) keepSmaller(best, *lossless);
  return std::move(*best);
}

// ---------------------------------------------------------------------------
// psnr over the whole volume (Codec::trained): one quantiser step.

/// At most this many store bricks are sampled (about 48 M voxels at 36^3): the
/// search below transforms each once per trial step.
constexpr std::size_t kMaxPsnrBlocks = 1024;
/// The search aims at P + kPsnrAim dB and stops inside [P + kPsnrLow, P + kPsnrHigh]:
/// the volume's PSNR must land in [P, P + 0.5] and the sample is an estimate.
constexpr double kPsnrAim = 0.25, kPsnrLow = 0.05, kPsnrHigh = 0.45;
constexpr int kMaxPsnrTrials = 14;

/// The estimated level-0 MSE of the volume the sample stands for when every
/// brick is quantised with `step`, exactly as encodeBrick's step mode does
/// (constant bricks and bricks the lossy path cannot take are exact).
template <typename T>
double sampleMse(const Settings& settings, const TrainingSample& sample, float step,
                 WorkerPool& pool) {
  const std::uint32_t e = sample.blockEdge;
  const BrickShape shape{sample.type, e, e, e};
  const int levels = levelsFor(settings, {e, e, e});
  const std::size_t blocks = sample.blockCount();
  std::vector<double> sums(blocks, 0.0);
  pool.parallelFor(blocks, [&](std::size_t b) {
    const auto voxels = sample.voxels.subspan(b * sample.blockBytes(), sample.blockBytes());
    if (bitwiseConstant(shape, voxels)) return;
    LossyEncoder<T> enc(shape, voxels, levels);
    if (!enc.usable()) return;
    const double all = enc.quantise(step);
    sums[b] =
        sample.interiors.empty()
            ? all
            : enc.squaredError({sample.apron, sample.apron, sample.apron}, sample.interiors[b]);
  });
  double sum = 0, counted = 0;
  for (std::size_t b = 0; b < blocks; ++b) {
    sum += sums[b];
    if (sample.interiors.empty()) {
      counted += double(shape.voxelCount());
    } else {
      const auto& in = sample.interiors[b];
      counted += double(in[0]) * in[1] * in[2];
    }
  }
  // Unsampled non-background bricks are like the sampled ones; background
  // bricks are stored empty and exact.
  if (sample.volumeBlocks > 0 && blocks > 0) sum *= double(sample.volumeBlocks) / double(blocks);
  const double voxelCount = sample.volumeVoxels > 0
                                ? double(sample.volumeVoxels)
                                : counted * (sample.volumeBlocks > 0 && blocks
                                                 ? double(sample.volumeBlocks) / double(blocks)
                                                 : 1.0);
  return voxelCount > 0 ? sum / voxelCount : 0.0;
}

/// The finite value range of the sample's voxels (0 if none).
template <typename T>
double sampleRange(const TrainingSample& sample) {
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  const std::size_t n = sample.voxels.size() / sizeof(T);
  for (std::size_t i = 0; i < n; ++i) {
    const double v = double(loadVoxel<T>(sample.voxels, i));
    if (!std::isfinite(v)) continue;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  return hi >= lo ? hi - lo : 0.0;
}

/// The step for psnr over the whole volume: a secant search on log MSE against
/// log step (MSE grows about as step^2, less at low rates), kept inside the
/// bracket found so far. nullopt: the target is out of the lossy path's reach.
template <typename T>
std::optional<float> volumeStep(const Settings& settings, const TrainingSample& sample,
                                WorkerPool& pool) {
  const double range = settings.range                      ? *settings.range
                       : sample.valueMax > sample.valueMin ? sample.valueMax - sample.valueMin
                                                           : sampleRange<T>(sample);
  if (!(range > 0)) return clampStep(1.0);  // a constant volume: every brick is exact
  const double targetMse = std::pow(range * std::pow(10.0, -settings.psnr / 20.0), 2);
  const double aim = std::log(targetMse) - kPsnrAim * std::log(10.0) / 10.0;
  const double low = std::log(targetMse) - kPsnrHigh * std::log(10.0) / 10.0;
  const double high = std::log(targetMse) - kPsnrLow * std::log(10.0) / 10.0;
  // log step -> log MSE of the trials; below: the largest step under the
  // target so far (the answer if the window is never hit), above: the smallest over.
  std::optional<std::pair<double, double>> below, above;
  double x = std::log(std::sqrt(12.0 * targetMse)), slope = 2.0;
  std::optional<std::pair<double, double>> last;
  for (int trial = 0; trial < kMaxPsnrTrials; ++trial) {
    const float step = clampStep(std::exp(x));
    const double mse = sampleMse<T>(settings, sample, step, pool);
    const double y = std::log(std::max(mse, 1e-300));
    if (y >= low && y <= high) return step;
    if (y < high) {
      if (!below || x > below->first) below = {x, y};
    } else if (!above || x < above->first) {
      above = {x, y};
    }
    if (last && std::fabs(x - last->first) > 1e-9)
      slope = std::clamp((y - last->second) / (x - last->first), 0.25, 4.0);
    last = {x, y};
    double next = x + (aim - y) / slope;
    if (below && above && (next <= below->first || next >= above->first))
      next = 0.5 * (below->first + above->first);  // outside the bracket: bisect
    if (!above && below && x < std::log(range) + 4 && next <= x) next = x + 1;
    if (!below && above && next >= x) next = x - 1;
    if (std::fabs(next - x) < 1e-6) break;
    x = next;
    if (x < std::log(range) - 40) break;  // a step 1e-17 of the range still misses
  }
  if (below) return clampStep(std::exp(below->first));
  return std::nullopt;
}

class WaveletCodec final : public Codec {
 public:
  explicit WaveletCodec(Settings settings) : settings_(settings) {}

  /// psnr asks for the store's bricks: the target is the volume's (level 0,
  /// every voxel), met with one quantiser step (volumeStep).
  std::optional<TrainingRequest> trainingRequest() const override {
    if (settings_.mode != Settings::Mode::kPsnr) return std::nullopt;
    return TrainingRequest{0, kMaxPsnrBlocks, true};
  }

  std::unique_ptr<Codec> trained(const TrainingSample& sample) const override {
    if (settings_.mode != Settings::Mode::kPsnr) return Codec::trained(sample);
    if (sample.blockEdge == 0 || sample.voxels.size() % sample.blockBytes() != 0)
      throw CodecError(Errc::kSizeMismatch,
                       "wavelet: the psnr sample is not a whole number of blocks");
    if (!sample.interiors.empty() && sample.interiors.size() != sample.blockCount())
      throw CodecError(Errc::kSizeMismatch, "wavelet: one interior per sampled block expected");
    WorkerPool serial(1);
    WorkerPool& pool = sample.pool ? *sample.pool : serial;
    const std::optional<float> step = visitVoxelType(
        sample.type, [&]<typename T>() { return volumeStep<T>(settings_, sample, pool); });
    Settings s = settings_;
    if (step) {
      s.mode = Settings::Mode::kStep;
      s.step = *step;
    } else {
      s.mode = Settings::Mode::kLossless;
    }
    return std::make_unique<WaveletCodec>(s);
  }

  std::string_view id() const override { return "wavelet"; }
  bool lossless() const override { return settings_.mode == Settings::Mode::kLossless; }

  std::vector<std::byte> encode(const BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    checkEncodeInput("wavelet", shape, voxels);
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

CodecRegistry::Entry waveletCodecEntry() {
  return {
      .id = "wavelet",
      .numericId = 3,
      .summary =
          "3D CDF 9/7 wavelet, run-lengths + zstd (or octree set partitioning + range coder), "
          "max-error "
          "bound, PSNR target or fixed step (lossy); CDF 5/3 lossless mode",
      .parameters =
          "mode: lossy|lossless (default lossy); max_error: > 0 (default 1); psnr: "
          "1..200 dB (the volume's level-0 PSNR when built; per brick when untrained); range: "
          "> 0 (default: the volume's, untrained the brick's); step: > 0 (one quantiser step "
          "for every brick); entropy: zstd|octree (default zstd: decodes at ZFP's speed; octree: "
          "14-17% fewer bits, a third of the decode speed); levels: 0..8 "
          "(default min(4, what the shape allows))",
      .factory = [](const CodecParams& params) -> std::unique_ptr<Codec> {
        const ParamReader reader(
            "wavelet", params, {"mode", "max_error", "psnr", "range", "levels", "step", "entropy"});
        auto fail = [](const std::string& what) {
          throw CodecError(Errc::kBadParameter, "wavelet: " + what);
        };
        Settings s;
        if (const auto it = params.find("mode"); it != params.end()) {
          if (it->second == "lossless") {
            s.mode = Settings::Mode::kLossless;
          } else if (it->second != "lossy") {
            fail("mode must be one of lossy, lossless, got '" + it->second + "'");
          }
        }
        const bool hasMaxError = params.contains("max_error");
        const bool hasPsnr = params.contains("psnr");
        const bool hasRange = params.contains("range");
        if (s.mode == Settings::Mode::kLossless && (hasMaxError || hasPsnr || hasRange))
          fail("mode=lossless takes no max_error, psnr or range");
        const bool hasStep = params.contains("step");
        if (hasStep && (hasMaxError || hasPsnr || s.mode == Settings::Mode::kLossless))
          fail("step excludes max_error, psnr and mode=lossless");
        if (hasMaxError && hasPsnr) fail("give either max_error or psnr, not both");
        if (const auto it = params.find("entropy"); it != params.end()) {
          if (it->second == "octree") {
            s.octree = true;
          } else if (it->second != "zstd") {
            fail("entropy must be one of zstd, octree, got '" + it->second + "'");
          }
        }
        if (hasRange && !hasPsnr) fail("range applies only with psnr");
        if (hasStep) {
          s.mode = Settings::Mode::kStep;
          s.step = reader.real("step", std::numeric_limits<double>::min(),
                               double(std::numeric_limits<float>::max()), 1);
        } else if (hasPsnr) {
          s.mode = Settings::Mode::kPsnr;
          s.psnr = reader.real("psnr", 1, 200, 0);
          if (hasRange) {
            s.range = reader.real("range", std::numeric_limits<double>::min(),
                                  std::numeric_limits<double>::max(), 1);
          }
        } else if (s.mode != Settings::Mode::kLossless) {
          s.maxError = reader.real("max_error", std::numeric_limits<double>::min(),
                                   std::numeric_limits<double>::max(), 1.0);
        }
        s.levels = int(reader.integer("levels", 0, kMaxWaveletLevels, -1));
        return std::make_unique<WaveletCodec>(s);
      },
  };
}

}  // namespace volstream::codec::detail
