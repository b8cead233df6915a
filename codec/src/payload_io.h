// Byte-level helpers shared by the lossy codecs (wavelet, zfp), private to
// codec/: a bounds-checked reader and a writer for little-endian fields and
// LEB128 varints, typed voxel access, and the exception list that carries
// voxels a lossy stage must not approximate (non-finite floats, and voxels the
// encoder found outside its error bound) back bit-exact.
// Formats: brickstore/FORMAT.md ("Brick payloads", "wavelet" and "zfp").
#pragma once

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <span>
#include <string>
#include <system_error>
#include <vector>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>

namespace volstream::codec::detail {

static_assert(std::endian::native == std::endian::little,
              "payload fields and voxels are little-endian; a big-endian host needs byte swaps");

/// Appends fields to a payload.
class ByteWriter {
 public:
  explicit ByteWriter(std::vector<std::byte>& out) : out_(out) {}

  void u8(std::uint8_t v) { out_.push_back(std::byte{v}); }
  void f32(float v) { bytes(&v, sizeof v); }
  void u16(std::uint16_t v) { bytes(&v, sizeof v); }
  void i16(std::int16_t v) { bytes(&v, sizeof v); }
  /// Unsigned LEB128: 7 bits per byte, low group first, high bit = "more follows".
  void varint(std::uint64_t v) {
    while (v >= 0x80) {
      u8(std::uint8_t(v | 0x80));
      v >>= 7;
    }
    u8(std::uint8_t(v));
  }
  void bytes(const void* data, std::size_t size) {
    const auto* p = static_cast<const std::byte*>(data);
    out_.insert(out_.end(), p, p + size);
  }

 private:
  std::vector<std::byte>& out_;
};

/// Appends an unsigned LEB128 varint to a plain byte vector (the streams inside a frame).
inline void appendVarint(std::vector<std::uint8_t>& out, std::uint64_t v) {
  while (v >= 0x80) {
    out.push_back(std::uint8_t(v | 0x80));
    v >>= 7;
  }
  out.push_back(std::uint8_t(v));
}

/// Zigzag map of a signed integer onto the unsigned ones: 0, -1, 1, -2 -> 0, 1, 2, 3.
inline std::uint64_t zigzag(std::int64_t v) {
  return (std::uint64_t(v) << 1) ^ std::uint64_t(v >> 63);
}
inline std::int64_t unzigzag(std::uint64_t u) {
  return std::int64_t(u >> 1) ^ -std::int64_t(u & 1);
}

/// Outcome of reading one field.
enum class ReadStatus { kOk, kTruncated, kMalformed };

/// Reads fields from an untrusted span; never reads outside it.
class ByteReader {
 public:
  explicit ByteReader(std::span<const std::byte> data) : data_(data) {}

  std::size_t position() const { return pos_; }
  std::size_t remaining() const { return data_.size() - pos_; }
  bool atEnd() const { return pos_ == data_.size(); }

  bool u8(std::uint8_t& v) {
    if (remaining() < 1) return false;
    v = std::to_integer<std::uint8_t>(data_[pos_++]);
    return true;
  }
  template <typename T>
  bool scalar(T& v) {
    if (remaining() < sizeof(T)) return false;
    std::memcpy(&v, data_.data() + pos_, sizeof(T));
    pos_ += sizeof(T);
    return true;
  }
  /// A span of `size` bytes, or false when fewer remain.
  bool take(std::size_t size, std::span<const std::byte>& out) {
    if (remaining() < size) return false;
    out = data_.subspan(pos_, size);
    pos_ += size;
    return true;
  }
  /// Unsigned LEB128 of at most 10 bytes whose value fits 64 bits; an encoding
  /// with a superfluous trailing zero group ("overlong") is malformed, so every
  /// value has exactly one encoding.
  ReadStatus varint(std::uint64_t& v) {
    v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
      if (pos_ >= data_.size()) return ReadStatus::kTruncated;
      const auto b = std::to_integer<std::uint8_t>(data_[pos_++]);
      if (shift == 63 && b > 1) return ReadStatus::kMalformed;
      v |= std::uint64_t(b & 0x7F) << shift;
      if (!(b & 0x80)) return (b == 0 && shift > 0) ? ReadStatus::kMalformed : ReadStatus::kOk;
    }
    return ReadStatus::kMalformed;
  }

 private:
  std::span<const std::byte> data_;
  std::size_t pos_ = 0;
};

/// The same varint rules over a plain byte buffer (the streams inside a frame):
/// returns false for a truncated, overlong or oversized encoding. `p` advances.
inline bool readVarint(const std::uint8_t*& p, const std::uint8_t* end, std::uint64_t& v) {
  // Fast path: one byte.
  if (p < end && *p < 0x80) {
    v = *p++;
    return true;
  }
  v = 0;
  for (int shift = 0; shift < 64; shift += 7) {
    if (p >= end) return false;
    const std::uint8_t b = *p++;
    if (shift == 63 && b > 1) return false;
    v |= std::uint64_t(b & 0x7F) << shift;
    if (!(b & 0x80)) return !(b == 0 && shift > 0);
  }
  return false;
}

// ---------------------------------------------------------------------------
// Voxels.

/// The smallest and largest value of an integer voxel type.
template <typename T>
constexpr double typeLowest() {
  return double(std::numeric_limits<T>::lowest());
}
template <typename T>
constexpr double typeHighest() {
  return double(std::numeric_limits<T>::max());
}

/// Rounds a reconstructed value to integer type T (FORMAT.md): clamp to T's
/// range in binary32 (NaN maps to the lowest value), then round half to even by
/// adding and subtracting 1.5 * 2^23 in binary32 (exact for |v| < 2^22). Written
/// without calls or branches so that the loops using it vectorise.
template <typename T>
inline T roundToInteger(float v) {
  constexpr float lo = float(std::numeric_limits<T>::lowest());
  constexpr float hi = float(std::numeric_limits<T>::max());
  constexpr float kMagic = 12582912.0f;  // 1.5 * 2^23
  float c = v > lo ? v : lo;             // NaN fails the comparison
  c = c < hi ? c : hi;
  c = (c + kMagic) - kMagic;
  return T(std::int32_t(c));
}

template <typename T>
inline T loadVoxel(std::span<const std::byte> voxels, std::size_t i) {
  T v;
  std::memcpy(&v, voxels.data() + i * sizeof(T), sizeof(T));
  return v;
}

template <typename T>
inline void storeVoxel(std::span<std::byte> voxels, std::size_t i, T v) {
  std::memcpy(voxels.data() + i * sizeof(T), &v, sizeof(T));
}

/// True if all voxels are bitwise equal (vacuously for an empty brick).
inline bool bitwiseConstant(const BrickShape& shape, std::span<const std::byte> voxels) {
  const std::size_t w = bytesPerVoxel(shape.type);
  for (std::size_t i = w; i < voxels.size(); i += w)
    if (std::memcmp(voxels.data() + i, voxels.data(), w) != 0) return false;
  return true;
}

// ---------------------------------------------------------------------------
// Exception list: voxels restored bit-exact after everything else.
//
// Stream layout (FORMAT.md): `count` position gaps as varints (position of entry
// e minus the position of entry e-1 minus 1, the first entry's position itself),
// then `count` voxel values of W bytes each, little-endian, in position order.

struct ExceptionList {
  std::vector<std::uint32_t> positions;  ///< strictly increasing voxel numbers
  std::vector<std::byte> values;         ///< W bytes per position

  std::size_t size() const { return positions.size(); }
  void add(std::uint32_t position, const std::byte* value, std::size_t w) {
    positions.push_back(position);
    values.insert(values.end(), value, value + w);
  }
  void serialize(std::vector<std::uint8_t>& out) const {
    std::int64_t previous = -1;
    for (std::uint32_t p : positions) {
      appendVarint(out, std::uint64_t(std::int64_t(p) - previous - 1));
      previous = p;
    }
    for (std::byte b : values) out.push_back(std::to_integer<std::uint8_t>(b));
  }
};

/// Largest serialized size of a `count`-entry list for voxels of `w` bytes in a
/// brick of `n` voxels (positions < n < 2^32: at most 5 varint bytes each).
inline std::uint64_t maxExceptionBytes(std::uint64_t count, std::size_t w) {
  return count * (5 + w);
}

/// Applies a serialized list of `count` entries from `stream` (exactly its bytes)
/// to `out`. Returns kCorruptEntropy for a malformed gap, a position at or past
/// the brick's end, or a stream that does not end with the last value.
inline std::error_code applyExceptions(std::span<const std::uint8_t> stream, std::uint64_t count,
                                       std::size_t w, std::span<std::byte> out) {
  const std::size_t n = out.size() / w;
  const std::uint8_t* p = stream.data();
  const std::uint8_t* end = stream.data() + stream.size();
  // Values follow all gaps; find where by walking the gaps first (no allocation).
  std::uint64_t position = 0;
  const std::uint8_t* gaps = p;
  for (std::uint64_t e = 0; e < count; ++e) {
    std::uint64_t gap;
    if (!readVarint(p, end, gap)) return Errc::kCorruptEntropy;
    if (gap >= n || position + gap >= n) return Errc::kCorruptEntropy;
    position += gap + 1;
  }
  if (std::uint64_t(end - p) != count * w) return Errc::kCorruptEntropy;
  const std::uint8_t* values = p;
  p = gaps;
  position = 0;
  for (std::uint64_t e = 0; e < count; ++e) {
    std::uint64_t gap;
    readVarint(p, end, gap);  // validated above
    position += gap;
    std::memcpy(out.data() + position * w, values + e * w, w);
    ++position;
  }
  return {};
}

/// Throws CodecError(kSizeMismatch) unless `voxels` fits `shape` (encode's check).
inline void checkEncodeInput(std::string_view codec, const BrickShape& shape,
                             std::span<const std::byte> voxels) {
  if (voxels.size() != shape.byteSize())
    throw CodecError(Errc::kSizeMismatch, std::string(codec) + ": encode got " +
                                              std::to_string(voxels.size()) + " bytes for a " +
                                              shape.toString() + " brick (" +
                                              std::to_string(shape.byteSize()) + " bytes)");
}

}  // namespace volstream::codec::detail
