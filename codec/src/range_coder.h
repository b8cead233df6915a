// An adaptive binary range coder (private to codec/), the entropy stage of the
// wavelet codec's kind 4 (brickstore/FORMAT.md, "wavelet", "Range coder").
//
// It is the carry-propagating range coder of Schindler / Subbotin in the form
// the LZMA format uses (byte-wise output with a one-byte carry cache, 32-bit
// range, normalisation whenever the range drops below 2^24) with adaptive
// binary models: each model holds the probability of a 0 in units of 2^-12 and
// moves by 1/32 of the distance to the coded bit after every use. "Direct"
// bits halve the range and need no model (for nearly uniform bits: low
// magnitude bits and signs).
//
// Every encoder output starts with a 0 byte and ends so that a decoder that
// has decoded every symbol has read exactly the whole stream and holds a code
// value of 0; the decoder checks both (FORMAT.md), which rejects almost every
// corrupted stream. The decoder never reads outside its span: past the end it
// reads zeros and remembers that it did.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace volstream::codec::detail {

inline constexpr int kProbBits = 12;
inline constexpr std::uint32_t kProbOne = 1u << kProbBits;
inline constexpr int kAdaptShift = 5;
inline constexpr std::uint32_t kTopValue = 1u << 24;

/// An adaptive binary model: probability of a 0 bit, in units of 2^-12.
struct BitModel {
  std::uint16_t p = std::uint16_t(kProbOne / 2);
};

class RangeEncoder {
 public:
  explicit RangeEncoder(std::vector<std::uint8_t>& out) : out_(out) {}

  void bit(BitModel& m, unsigned b) {
    const std::uint32_t bound = (range_ >> kProbBits) * m.p;
    if (b == 0) {
      range_ = bound;
      m.p = std::uint16_t(m.p + ((kProbOne - m.p) >> kAdaptShift));
    } else {
      low_ += bound;
      range_ -= bound;
      m.p = std::uint16_t(m.p - (m.p >> kAdaptShift));
    }
    while (range_ < kTopValue) {
      range_ <<= 8;
      shiftLow();
    }
  }

  /// The low `count` bits of `value`, most significant first, each with p = 1/2.
  void direct(std::uint32_t value, int count) {
    for (int i = count - 1; i >= 0; --i) {
      range_ >>= 1;
      if ((value >> i) & 1u) low_ += range_;
      while (range_ < kTopValue) {
        range_ <<= 8;
        shiftLow();
      }
    }
  }

  /// Flushes the state; call once, after the last symbol.
  void finish() {
    for (int i = 0; i < 5; ++i) shiftLow();
  }

 private:
  void shiftLow() {
    if (std::uint32_t(low_) < 0xFF000000u || (low_ >> 32) != 0) {
      const auto carry = std::uint8_t(low_ >> 32);
      std::uint8_t pending = cache_;
      do {
        out_.push_back(std::uint8_t(pending + carry));
        pending = 0xFF;
      } while (--cacheSize_ != 0);
      cache_ = std::uint8_t(low_ >> 24);
    }
    ++cacheSize_;
    low_ = (low_ & 0x00FFFFFFu) << 8;
  }

  std::vector<std::uint8_t>& out_;
  std::uint64_t low_ = 0;
  std::uint32_t range_ = 0xFFFFFFFFu;
  std::uint8_t cache_ = 0;
  std::uint64_t cacheSize_ = 1;
};

class RangeDecoder {
 public:
  /// Starts decoding `size` bytes at `data`: reads the first five.
  RangeDecoder(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {
    first_ = next();
    for (int i = 0; i < 4; ++i) code_ = (code_ << 8) | next();
  }

  /// False if the stream cannot be an encoder's output: its first byte is not
  /// 0, or the initial code is not below the initial range.
  bool validStart() const { return first_ == 0 && code_ < range_; }

  unsigned bit(BitModel& m) {
    const std::uint32_t bound = (range_ >> kProbBits) * m.p;
    unsigned b;
    if (code_ < bound) {
      range_ = bound;
      m.p = std::uint16_t(m.p + ((kProbOne - m.p) >> kAdaptShift));
      b = 0;
    } else {
      code_ -= bound;
      range_ -= bound;
      m.p = std::uint16_t(m.p - (m.p >> kAdaptShift));
      b = 1;
    }
    while (range_ < kTopValue) {
      range_ <<= 8;
      code_ = (code_ << 8) | next();
    }
    return b;
  }

  std::uint32_t direct(int count) {
    std::uint32_t v = 0;
    for (int i = 0; i < count; ++i) {
      range_ >>= 1;
      // code_ >= range_ means a 1; the subtraction is branch-free.
      const std::uint32_t one = code_ >= range_ ? 1u : 0u;
      code_ -= range_ & (0u - one);
      v = (v << 1) | one;
      while (range_ < kTopValue) {
        range_ <<= 8;
        code_ = (code_ << 8) | next();
      }
    }
    return v;
  }

  /// True once every symbol is decoded if the stream was exactly an encoder's
  /// output for them: all bytes read, none past the end, and a code of 0.
  bool finishedExactly() const { return pos_ == size_ && overrun_ == 0 && code_ == 0; }

 private:
  std::uint32_t next() {
    if (pos_ < size_) return data_[pos_++];
    ++overrun_;
    return 0;
  }

  const std::uint8_t* data_;
  std::size_t size_;
  std::size_t pos_ = 0;
  std::size_t overrun_ = 0;
  std::uint32_t range_ = 0xFFFFFFFFu;
  std::uint32_t code_ = 0;
  std::uint32_t first_ = 0;
};

}  // namespace volstream::codec::detail
