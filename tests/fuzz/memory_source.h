// A ByteSource over the fuzzer's input bytes (no file, no syscalls), so store
// targets spend their time in the reader, not in write(2).
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>

#include <volstream/brickstore/byte_source.h>

namespace volstream::fuzz {

class MemorySource final : public brickstore::ByteSource {
 public:
  MemorySource(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
  const std::string& name() const override { return name_; }
  std::uint64_t size() const override { return size_; }
  std::string identity() const override { return "fuzz"; }
  brickstore::IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    if (offset >= size_) return {0, {}};
    const std::size_t n = std::min<std::uint64_t>(out.size(), size_ - offset);
    std::memcpy(out.data(), data_ + offset, n);
    return {n, {}};
  }

 private:
  const std::uint8_t* data_;
  std::size_t size_;
  std::string name_ = "fuzz.vbs";
};

}  // namespace volstream::fuzz
