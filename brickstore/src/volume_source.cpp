#include <volstream/brickstore/volume_source.h>

#include <algorithm>
#include <vector>

namespace volstream::brickstore {

std::uint64_t slicesPerSlab(const VolumeDesc& desc, std::uint64_t byteBudget) {
  const std::uint64_t slice = std::max<std::uint64_t>(desc.sliceBytes(), 1);
  return std::clamp<std::uint64_t>(byteBudget / slice, 1, std::max<std::uint64_t>(desc.dims.z, 1));
}

void forEachSlab(
    VolumeSource& source, std::uint64_t byteBudget,
    const std::function<void(std::uint64_t, std::uint64_t, std::span<const std::byte>)>& fn) {
  const VolumeDesc& desc = source.desc();
  const std::uint64_t step = slicesPerSlab(desc, byteBudget);
  std::vector<std::byte> slab(step * desc.sliceBytes());
  for (std::uint64_t z0 = 0; z0 < desc.dims.z; z0 += step) {
    const std::uint64_t count = std::min(step, desc.dims.z - z0);
    std::span<std::byte> out(slab.data(), count * desc.sliceBytes());
    source.readSlab(z0, count, out);
    fn(z0, count, out);
  }
}

}  // namespace volstream::brickstore
