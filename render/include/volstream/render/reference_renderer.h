// The CPU reference renderer: the ground truth every error is measured against
// (DESIGN.md "Rendering model"), not a fallback. Full-resolution level-0 data,
// double precision, trilinear reconstruction, fine steps, exact front-to-back
// compositing with opacity correction; the same camera and transfer function
// as the GPU ray caster.
#pragma once

#include <cstdint>
#include <limits>
#include <vector>

#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/image.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

struct ReferenceSettings {
  int width = 128, height = 128;
  /// kSlice: one trilinear sample where each pixel's ray meets the plane
  /// through camera.target normal to the view direction (see RenderMode).
  RenderMode mode = RenderMode::kDvr;
  /// Step along the ray in level-0 voxels of the smallest spacing (ch. 20: at
  /// least two samples per voxel; the default is four).
  double stepVoxels = 0.25;
  int threads = 0;  ///< 0: hardware concurrency
  /// DVR: Blinn-Phong shading (iso always shades). Gradients by central
  /// differences of the trilinear field, half a voxel either side.
  bool shading = false;
  Lighting lighting{};
  /// Iso mode: the iso value (store units); NaN: resolveIsoValue's default.
  /// The crossing is found by bisection between the samples that bracket it.
  double isoValue = std::numeric_limits<double>::quiet_NaN();
  /// DVR: pre-integrated classification (ch. 22) with exact segment integrals
  /// (SegmentIntegrator, no table): samples at both ends of each step, the
  /// segment between them integrated with the scalar linear along it; shading
  /// at the segment's back end (as the GPU ray caster).
  bool preintegration = false;
};

class ReferenceRenderer {
 public:
  /// Reads every level-0 voxel of `store` into memory (4 bytes per voxel) through
  /// brickstore::readRegion. Throws Error(kInvalidArgument) when that exceeds
  /// `maxBytes`, and brickstore::Error naming the brick when one cannot be read.
  ReferenceRenderer(const brickstore::Store& store, const codec::CodecRegistry& codecs,
                    std::uint64_t maxBytes = std::uint64_t{4} << 30);

  /// Renders one image. Throws Error(kBadCamera) / Error(kInvalidArgument) for a
  /// bad camera, size or step. Thread-safe (const; threads share the voxels).
  Image render(const Camera& camera, const TransferFunction& tf,
               const ReferenceSettings& settings) const;

  /// Trilinear value at voxel-space position c (voxel centre i at c = i), with
  /// clamp-to-edge outside: what the bricks' clamped aprons also hold. NaN
  /// when it is not finite (a NaN or infinite voxel among the eight): such
  /// samples are skipped, as on the GPU, whose filtering of an infinity
  /// (a + w (b - a)) gives NaN as often as infinity.
  double sample(double cx, double cy, double cz) const;
  /// Gradient of the trilinear field at voxel-space c by central differences
  /// (half a voxel either side), in store units per world unit.
  Vec3 gradient(const Vec3& c) const;

 private:
  brickstore::StoreHeader header_;
  std::vector<float> voxels_;
};

}  // namespace volstream::render
