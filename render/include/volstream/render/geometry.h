// Small double-precision vector and box types shared by the camera, the LOD
// selection and the reference renderer (no third-party math types in the API).
#pragma once

#include <algorithm>
#include <cmath>
#include <string>

namespace volstream::render {

struct Vec3 {
  double x = 0, y = 0, z = 0;

  constexpr Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
  constexpr Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
  constexpr Vec3 operator*(double s) const { return {x * s, y * s, z * s}; }
  constexpr Vec3 operator*(const Vec3& o) const { return {x * o.x, y * o.y, z * o.z}; }
  constexpr Vec3 operator/(const Vec3& o) const { return {x / o.x, y / o.y, z / o.z}; }
  constexpr double operator[](int axis) const { return axis == 0 ? x : axis == 1 ? y : z; }
  bool operator==(const Vec3&) const = default;
  bool finite() const { return std::isfinite(x) && std::isfinite(y) && std::isfinite(z); }
  /// "(1, 2, 3)".
  std::string toString() const;
};

constexpr double dot(const Vec3& a, const Vec3& b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}
constexpr Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double length(const Vec3& v) {
  return std::sqrt(dot(v, v));
}
inline Vec3 normalize(const Vec3& v) {
  return v * (1.0 / length(v));
}

/// Axis-aligned box [lo, hi] in world units.
struct Box3 {
  Vec3 lo, hi;

  Vec3 centre() const { return (lo + hi) * 0.5; }
  Vec3 extent() const { return hi - lo; }
  bool contains(const Vec3& p) const {
    return p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y && p.z >= lo.z && p.z <= hi.z;
  }
  /// Euclidean distance from p to the box (0 inside).
  double distance(const Vec3& p) const {
    const double dx = std::max({lo.x - p.x, 0.0, p.x - hi.x});
    const double dy = std::max({lo.y - p.y, 0.0, p.y - hi.y});
    const double dz = std::max({lo.z - p.z, 0.0, p.z - hi.z});
    return std::sqrt(dx * dx + dy * dy + dz * dz);
  }
};

/// Ray-box slab intersection: the parameter interval [t0, t1] where
/// origin + t * dir is inside `box` (t0 > t1 when it misses). Zero direction
/// components are handled (the ray is inside the slab or misses it entirely).
inline void intersectBox(const Box3& box, const Vec3& origin, const Vec3& dir, double& t0,
                         double& t1) {
  t0 = -INFINITY;
  t1 = INFINITY;
  for (int a = 0; a < 3; ++a) {
    const double o = origin[a], d = dir[a], lo = box.lo[a], hi = box.hi[a];
    if (d == 0) {
      if (o < lo || o > hi) {
        t0 = INFINITY;
        t1 = -INFINITY;
        return;
      }
      continue;
    }
    double ta = (lo - o) / d, tb = (hi - o) / d;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
}

}  // namespace volstream::render
