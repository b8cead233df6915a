#include <volstream/render/render_settings.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include <volstream/render/errc.h>

namespace volstream::render {

std::string_view toString(RenderMode mode) {
  switch (mode) {
    case RenderMode::kDvr:
      return "dvr";
    case RenderMode::kMip:
      return "mip";
    case RenderMode::kIso:
      return "iso";
    case RenderMode::kSlice:
      return "slice";
  }
  return "?";
}

std::optional<RenderMode> parseRenderMode(std::string_view s) {
  if (s == "dvr") return RenderMode::kDvr;
  if (s == "mip") return RenderMode::kMip;
  if (s == "iso") return RenderMode::kIso;
  if (s == "slice") return RenderMode::kSlice;
  return std::nullopt;
}

double resolveIsoValue(double requested, const TransferFunction& tf) {
  if (std::isfinite(requested)) return requested;
  const auto& table = tf.table();
  const auto [lo, hi] = tf.resolvedDomain();
  for (std::size_t i = 0; i < table.size(); ++i)
    if (table[i][3] > 0) {
      // Entry i-1 has zero opacity: interpolation is non-zero just past it.
      const double x = i == 0 ? 0.0 : double(i - 1) / double(table.size() - 1);
      return lo + x * (hi - lo);
    }
  throw Error(Errc::kInvalidArgument,
              "iso mode needs an iso value: the transfer function is transparent everywhere");
}

TransferFunction isoCullingFunction(const TransferFunction& tf, double iso) {
  const auto [lo, hi] = tf.resolvedDomain();
  const double x = std::clamp((iso - lo) / (hi - lo), 0.0, 1.0);
  const double below = std::max(0.0, std::nextafter(x, -1.0));
  std::vector<TfPoint> points;
  if (x > 0) points.push_back({below, {0, 0, 0, 0}});
  points.push_back({x, {1, 1, 1, 1}});
  return TransferFunction::fromPoints(std::move(points), tf.resolution(), std::pair{lo, hi});
}

TransferFunction bindToStore(const TransferFunction& tf, const brickstore::StoreHeader& header) {
  return tf.withDomain({header.valueMin, header.valueMax});
}

bool SlicePlane::intersects(const Box3& box, double slack) const {
  // The box's extent along the normal around its centre (its support function).
  const Vec3 half = box.extent() * 0.5;
  const double radius =
      std::abs(normal.x) * half.x + std::abs(normal.y) * half.y + std::abs(normal.z) * half.z;
  return std::abs(distance(box.centre())) <= radius + slack;
}

Box3 worldBox(const brickstore::StoreHeader& h) {
  return {{0, 0, 0},
          {double(h.dims.x) * h.spacing[0], double(h.dims.y) * h.spacing[1],
           double(h.dims.z) * h.spacing[2]}};
}

double referenceStep(const brickstore::StoreHeader& h) {
  return std::min({h.spacing[0], h.spacing[1], h.spacing[2]});
}

}  // namespace volstream::render
