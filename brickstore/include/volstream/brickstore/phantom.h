// Built-in procedural volumes, generated slab by slab at any size.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include <volstream/brickstore/volume_source.h>

namespace volstream::brickstore {

enum class PhantomKind {
  kSheppLogan,     ///< 3D Shepp-Logan head (Kak & Slaney's ten ellipsoids)
  kMarschnerLobb,  ///< Marschner & Lobb 1994 test signal, f_M = 6, alpha = 0.25
  kCloud,          ///< sparse noise-modulated blobs in mostly empty space
};

std::string_view toString(PhantomKind kind);  ///< "shepp-logan", "marschner-lobb", "cloud"
std::optional<PhantomKind> parsePhantomKind(std::string_view s);

struct PhantomSpec {
  PhantomKind kind = PhantomKind::kSheppLogan;
  Dims dims{64, 64, 64};
  VoxelType type = VoxelType::kU8;
  /// "phantom:shepp-logan:64x64x64:u8".
  std::string toString() const;
};

/// Parses "phantom:KIND:XxYxZ[:TYPE]". Returns nullopt if `spec` does not start
/// with "phantom:"; throws Error(kInvalidArgument) if it does but is malformed.
std::optional<PhantomSpec> parsePhantomSpec(std::string_view spec);

/// The phantom's value at normalised position p in [-1,1]^3 (voxel centres map
/// to (2i+1)/n - 1), in [0,1]. This is the analytic definition the source
/// samples: at voxel centres for Marschner-Lobb and cloud. Shepp-Logan
/// (piecewise constant) is returned unblurred here; its source blurs it by a
/// scanner's point-spread function, a Gaussian of 0.7 voxels per axis: a voxel
/// holds clamp(sum_i rho_i * Phi(-d_i / 0.7), 0, 1) at its centre, Phi the
/// standard normal CDF and d_i = (r_i - 1) / |grad r_i| ellipsoid i's
/// first-order signed distance in voxels (r_i its scaled radius, the gradient
/// taken per voxel index), exactly 1 or 0 where r_i is more than
/// 3.15 * max_axis(2 / n) / min(a, b, c) inside or outside 1. Centre samples
/// terrace every surface and a box average still aliases: both show as
/// concentric rings in any rendering.
double phantomValue(PhantomKind kind, double x, double y, double z);

/// A source generating the phantom; values in [0,1] are scaled to the type's
/// range (u8: 0..255, u16: 0..65535, i16: 0..32767; f32 unscaled) and rounded.
/// Shepp-Logan and cloud declare background 0 (their empty space).
std::unique_ptr<VolumeSource> makePhantomSource(const PhantomSpec& spec);

}  // namespace volstream::brickstore
