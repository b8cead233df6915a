// The camera model shared by the GPU ray caster and the CPU reference renderer.
//
// World space: the volume occupies the box [0, dims * spacing] (level-0 voxel
// (i, j, k) has its centre at ((i + 0.5) sx, (j + 0.5) sy, (k + 0.5) sz)). A
// camera may sit anywhere, inside the volume included.
#pragma once

#include <string>
#include <string_view>

#include <volstream/render/geometry.h>

namespace volstream::render {

enum class Projection { kPerspective, kOrthographic };

/// A look-at camera.
struct Camera {
  Projection projection = Projection::kPerspective;
  Vec3 eye{0, 0, 1}, target{0, 0, 0}, up{0, 1, 0};
  double fovYDegrees = 40;  ///< perspective: full vertical field of view, (0, 180)
  double orthoHeight = 1;   ///< orthographic: world-space height of the view, > 0

  /// "perspective eye (1, 2, 3) target (...) up (...) fov 40".
  std::string toString() const;
};

/// One ray: origin + t * dir, t >= 0 (dir is unit length).
struct Ray {
  Vec3 origin, dir;
};

/// A validated camera for one image size: an orthonormal basis and the per-pixel
/// ray setup. Pixel (px, py) has its centre at (px + 0.5, py + 0.5); row 0 is the
/// top of the image. The GPU shader uses the same formulas (in float).
class CameraFrame {
 public:
  /// Throws Error(kBadCamera) naming the problem: a non-finite vector or angle,
  /// eye == target, an up vector that is zero or parallel to the view direction,
  /// a field of view outside (0, 180) degrees, a non-positive ortho height; and
  /// Error(kInvalidArgument) for a non-positive image size.
  CameraFrame(const Camera& camera, int width, int height);

  const Camera& camera() const { return camera_; }
  int width() const { return width_; }
  int height() const { return height_; }
  bool orthographic() const { return camera_.projection == Projection::kOrthographic; }
  const Vec3& eye() const { return camera_.eye; }
  const Vec3& forward() const { return forward_; }
  /// Right and up scaled to the half extent of the image plane at distance 1
  /// (perspective) or in world units (orthographic).
  const Vec3& rightScaled() const { return rightScaled_; }
  const Vec3& upScaled() const { return upScaled_; }

  /// The ray through image position (px, py) in pixels (use px + 0.5 for a centre).
  Ray ray(double px, double py) const;
  /// World-space size of one pixel at distance `distance` along the view
  /// direction (orthographic: independent of distance).
  double pixelSizeAt(double distance) const;
  /// Conservative test: false only if `box` lies entirely outside the view
  /// frustum (the side planes and, for perspective, the eye plane).
  bool mayBeVisible(const Box3& box) const;

 private:
  Camera camera_;
  int width_, height_;
  Vec3 forward_, right_, up_, rightScaled_, upScaled_;
};

/// Parses camera JSON:
///   {"projection": "perspective"|"orthographic", "eye": [x,y,z], "target": [x,y,z],
///    "up": [x,y,z], "fov_y_deg": 40, "ortho_height": 100}
/// "eye" and "target" are required; unknown keys are errors naming the key and
/// the accepted ones. `what` names the input in messages. Throws Error(kBadCamera).
Camera parseCameraJson(std::string_view text, const std::string& what);
/// Reads and parses a camera file. Throws Error(kBadCamera), also for I/O errors.
Camera loadCameraFile(const std::string& path);

/// View `index` of an orbit of `count` views around `box`: the eye circles the
/// box centre about the world z axis at `elevationDegrees` above the xy plane,
/// at a distance where the box's bounding sphere fills the view vertically.
Camera orbitCamera(const Box3& box, int index, int count, double fovYDegrees = 40,
                   double elevationDegrees = 20);

}  // namespace volstream::render
