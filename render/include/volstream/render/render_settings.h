// What both renderers share: the compositing mode and how a transfer function's
// default domain binds to a store.
#pragma once

#include <optional>
#include <string_view>

#include <volstream/brickstore/store.h>
#include <volstream/render/geometry.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

enum class RenderMode {
  kDvr,  ///< front-to-back emission-absorption compositing (course notes eq. 5.1)
  kMip,  ///< maximum intensity projection, classified after the maximum (ch. 1.3)
  kIso,  ///< first hit of the iso-surface, shaded, coloured by the TF at the iso value
  /// One sample per pixel on the plane through camera.target perpendicular to
  /// the view direction (axial / coronal / sagittal views with an orthographic
  /// camera): rgb = the transfer function's colour of the value there (not
  /// weighted by its opacity), alpha = 1 where the plane is inside the volume,
  /// 0 elsewhere (opaque over black). No empty-space culling (a transparent
  /// value still has a colour); the selection keeps only nodes the plane cuts.
  kSlice,
};

/// "dvr", "mip", "iso", "slice".
std::string_view toString(RenderMode mode);
/// Parses "dvr", "mip", "iso" or "slice"; nullopt otherwise.
std::optional<RenderMode> parseRenderMode(std::string_view s);

/// Blinn-Phong with a headlight (course notes ch. 5 "Local Illumination"), the
/// factors of the VTK peer scene. Two-sided: |n . l|. The colour of a sample
/// becomes c * (ambient + diffuse |n.l|) + specular |n.h|^power; a sample with
/// a zero gradient gets the ambient term only.
struct Lighting {
  double ambient = 0.2, diffuse = 0.7, specular = 0.2, power = 10;
};

/// The iso value iso mode uses: `requested` when finite, else the lowest value
/// (store units) the transfer function gives non-zero opacity. Throws
/// Error(kInvalidArgument) when there is none (a transparent transfer
/// function). `tf` must have a domain (bindToStore).
double resolveIsoValue(double requested, const TransferFunction& tf);

/// What empty-space culling uses in iso mode: opacity 0 below `iso`, 1 from
/// it (same domain and resolution as `tf`): a region is skipped when its
/// maximum is below the iso value.
TransferFunction isoCullingFunction(const TransferFunction& tf, double iso);

/// `tf` with its default domain bound to the store's finite value range.
TransferFunction bindToStore(const TransferFunction& tf, const brickstore::StoreHeader& header);

/// Slice mode's plane: through camera.target, normal along the view direction.
struct SlicePlane {
  Vec3 point, normal;  ///< normal of unit length
  /// Signed distance of p from the plane.
  double distance(const Vec3& p) const { return dot(p - point, normal); }
  /// Whether the plane cuts (or touches, within `slack` world units) `box`.
  bool intersects(const Box3& box, double slack = 0) const;
};

/// The world box [0, dims * spacing] the store's volume occupies.
Box3 worldBox(const brickstore::StoreHeader& header);

/// The reference step Δx₀ that transfer-function opacities are given for: one
/// level-0 voxel of the smallest spacing (course notes ch. 20).
double referenceStep(const brickstore::StoreHeader& header);

}  // namespace volstream::render
