// Orbit cameras around a dataset, the same as render/'s orbitCamera
// (render/src/camera.cpp; re-derived here because the client links only the
// protocol): eye on a circle about the world z axis through the volume's
// centre, at `elevationDeg`, at the distance where the bounding sphere fills
// the vertical field of view.
#pragma once

#include <volstream/protocol/messages.h>

namespace volstream::client {

inline constexpr double kOrbitFovDeg = 40;
inline constexpr double kOrbitElevationDeg = 20;

/// View `index` of `count`: with the box [0, dims x spacing], centre c and
/// radius r = half its diagonal, d = r / sin(fov / 2), a = 2 pi index / count,
/// e = elevation: eye = c + d (cos e cos a, cos e sin a, sin e), target = c,
/// up = (0, 0, 1), perspective with the given fov. `index` may be fractional
/// (continuous rotation).
protocol::CameraMsg orbitCamera(const protocol::DatasetInfo& dataset, double index, double count,
                                double fovYDeg = kOrbitFovDeg,
                                double elevationDeg = kOrbitElevationDeg);

}  // namespace volstream::client
