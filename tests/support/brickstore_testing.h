// Test helpers shared by the brickstore tests: asserting a specific error with a
// one-line message, and a volume held in memory as a VolumeSource.
#pragma once

#include <array>
#include <cstring>
#include <functional>
#include <initializer_list>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/volume_source.h>
#include <volstream/codec/check.h>

namespace volstream::testing {

/// Expects fn() to throw brickstore::Error with `code` whose message is one line
/// and contains every fragment.
inline void expectError(const std::function<void()>& fn, brickstore::Errc code,
                        std::initializer_list<std::string> fragments,
                        const std::string& context = "") {
  try {
    fn();
    ADD_FAILURE() << "no error thrown " << context;
  } catch (const brickstore::Error& e) {
    const std::string what = e.what();
    EXPECT_EQ(e.errc(), code) << what << " " << context;
    for (const std::string& f : fragments)
      EXPECT_NE(what.find(f), std::string::npos)
          << "'" << f << "' not in: " << what << " " << context;
    EXPECT_EQ(what.find('\n'), std::string::npos) << "message is not one line: " << what;
  }
}

inline void expectError(const std::function<void()>& fn, brickstore::Errc code,
                        const std::string& fragment, const std::string& context = "") {
  expectError(fn, code, {fragment}, context);
}

/// Voxels held in memory, served as a VolumeSource; counts readSlab calls.
template <typename T>
class MemorySource final : public brickstore::VolumeSource {
 public:
  MemorySource(brickstore::Dims dims, codec::VoxelType type, std::vector<T> values,
               std::array<double, 3> spacing = {1.0, 1.0, 1.0})
      : values_(std::move(values)) {
    VS_CHECK_EQ(values_.size(), dims.voxelCount());
    desc_.dims = dims;
    desc_.type = type;
    desc_.spacing = spacing;
    desc_.source = "memory";
    desc_.format = "memory";
  }
  const brickstore::VolumeDesc& desc() const override { return desc_; }
  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    VS_CHECK_EQ(out.size(), count * desc_.sliceBytes());
    std::memcpy(out.data(), values_.data() + z0 * desc_.sliceVoxels(), out.size());
    ++reads;
  }
  int reads = 0;

 private:
  brickstore::VolumeDesc desc_;
  std::vector<T> values_;
};

}  // namespace volstream::testing
