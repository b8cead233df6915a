// The one interface every importer implements: a volume read slab by slab.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <span>

#include <volstream/brickstore/volume.h>

namespace volstream::brickstore {

/// A volume that yields its voxels a range of z slices at a time, so nothing
/// downstream ever needs the whole volume in memory.
///
/// Thread-safety: an instance is used by one thread at a time. Sequential
/// ascending reads are the fast path; any other order is allowed but may be slow
/// (a gzip stream is re-read from its start to go backwards).
class VolumeSource {
 public:
  virtual ~VolumeSource() = default;

  /// The volume's dims, type and spacing; valid for the life of the source.
  virtual const VolumeDesc& desc() const = 0;

  /// Reads slices [z0, z0 + count) into `out`, x fastest, then y, then z, in the
  /// host's byte order and desc().type. `out.size()` must be count * desc().sliceBytes()
  /// and z0 + count <= desc().dims.z (programming errors: VS_CHECK).
  /// Throws Error naming the file and the slice when the data is bad or unreadable.
  virtual void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) = 0;
};

/// How many slices fit in `byteBudget` (at least 1, at most dims.z).
std::uint64_t slicesPerSlab(const VolumeDesc& desc, std::uint64_t byteBudget);

/// Reads the whole source front to back in slabs of at most `byteBudget` bytes
/// (at least one slice) and calls fn(z0, count, voxels) for each, in order.
void forEachSlab(
    VolumeSource& source, std::uint64_t byteBudget,
    const std::function<void(std::uint64_t z0, std::uint64_t count, std::span<const std::byte>)>&
        fn);

}  // namespace volstream::brickstore
