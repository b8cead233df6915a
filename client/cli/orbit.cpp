#include "orbit.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace volstream::client {

protocol::CameraMsg orbitCamera(const protocol::DatasetInfo& dataset, double index, double count,
                                double fovYDeg, double elevationDeg) {
  protocol::Vec3 extent{};
  for (int i = 0; i < 3; ++i) extent[i] = double(dataset.dims[i]) * dataset.spacing[i];
  const protocol::Vec3 centre{extent[0] / 2, extent[1] / 2, extent[2] / 2};
  const double radius =
      0.5 * std::sqrt(extent[0] * extent[0] + extent[1] * extent[1] + extent[2] * extent[2]);
  const double distance = radius / std::sin(fovYDeg * std::numbers::pi / 360.0);
  const double azimuth = 2.0 * std::numbers::pi * index / std::max(count, 1.0);
  const double elevation = elevationDeg * std::numbers::pi / 180.0;
  protocol::CameraMsg c;
  c.view = protocol::ViewKind::k3d;
  c.orthographic = false;
  c.fovYDeg = fovYDeg;
  c.target = centre;
  c.up = {0, 0, 1};
  c.eye = {centre[0] + distance * std::cos(azimuth) * std::cos(elevation),
           centre[1] + distance * std::sin(azimuth) * std::cos(elevation),
           centre[2] + distance * std::sin(elevation)};
  return c;
}

}  // namespace volstream::client
