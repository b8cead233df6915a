#include "camera_fields.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace volstream::protocol::detail {
namespace {

// Camera coordinates are bounded so that differences never overflow binary64
// and the renderer's binary32 conversion stays finite (PROTOCOL.md "Vec3").
constexpr double kMaxCoordinate = 1e30;
// Degeneracy thresholds (PROTOCOL.md `bad_camera`): a direction shorter than
// this fraction of the coordinates' magnitude is lost in binary32 rounding.
constexpr double kRelativeEpsilon = 1e-6;
constexpr double kAbsoluteEpsilon = 1e-20;

Vec3 readVec3(const ObjectReader& r, std::string_view field, const Json& v) {
  constexpr std::string_view kExpected = "an array of 3 finite numbers of magnitude <= 1e+30";
  if (!v.is_array() || v.size() != 3) r.badField(field, v, kExpected);
  Vec3 out{};
  for (std::size_t i = 0; i < 3; ++i) {
    if (!v[i].is_number()) r.badField(field, v, kExpected);
    out[i] = v[i].get<double>();
    if (!std::isfinite(out[i]) || std::abs(out[i]) > kMaxCoordinate) {
      r.badField(field, v, kExpected);
    }
  }
  return out;
}

double normInf(const Vec3& v) {
  return std::max({std::abs(v[0]), std::abs(v[1]), std::abs(v[2])});
}

std::string vecText(const Vec3& v) {
  return "[" + formatNumber(v[0]) + ", " + formatNumber(v[1]) + ", " + formatNumber(v[2]) + "]";
}

void checkNotDegenerate(const CameraMsg& c, const Context& ctx) {
  const Vec3 d{c.target[0] - c.eye[0], c.target[1] - c.eye[1], c.target[2] - c.eye[2]};
  const double dn = normInf(d);
  const double scale = std::max(normInf(c.eye), normInf(c.target));
  if (dn <= std::max(kRelativeEpsilon * scale, kAbsoluteEpsilon)) {
    ctx.fail(Errc::kBadCamera, "eye " + vecText(c.eye) + " equals target " + vecText(c.target));
  }
  const double un = normInf(c.up);
  if (un < kAbsoluteEpsilon) ctx.fail(Errc::kBadCamera, "up " + vecText(c.up) + " is zero");
  // sin(angle) between up and the view direction, both scaled to unit
  // infinity norm first so that nothing overflows or underflows.
  const Vec3 a{d[0] / dn, d[1] / dn, d[2] / dn};
  const Vec3 b{c.up[0] / un, c.up[1] / un, c.up[2] / un};
  const Vec3 x{a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
  auto len = [](const Vec3& v) { return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); };
  if (len(x) < kRelativeEpsilon * len(a) * len(b)) {
    ctx.fail(Errc::kBadCamera,
             "up " + vecText(c.up) + " is parallel to the view direction " + vecText(d));
  }
}

}  // namespace

CameraMsg readCamera(const ObjectReader& r) {
  CameraMsg c;
  if (const Json* v = r.find("view")) {
    constexpr std::string_view kExpected = "\"3d\" (the only view with a free camera)";
    if (!v->is_string() || v->get_ref<const std::string&>() != "3d")
      r.badField("view", *v, kExpected);
  }
  c.eye = readVec3(r, "eye", r.require("eye"));
  c.target = readVec3(r, "target", r.require("target"));
  if (const Json* v = r.find("up")) c.up = readVec3(r, "up", *v);
  if (const Json* v = r.find("projection")) {
    constexpr std::string_view kExpected = "\"perspective\" or \"orthographic\"";
    if (!v->is_string()) r.badField("projection", *v, kExpected);
    const auto& s = v->get_ref<const std::string&>();
    if (s != "perspective" && s != "orthographic") r.badField("projection", *v, kExpected);
    c.orthographic = s == "orthographic";
  }
  c.fovYDeg = r.optNumberIn("fov_y_deg", 0, 180, /*loOpen=*/true, /*hiOpen=*/true).value_or(40);
  c.orthoHeight = r.optNumberIn("ortho_height", 0, std::numeric_limits<double>::infinity(),
                                /*loOpen=*/true)
                      .value_or(1);
  checkNotDegenerate(c, r.context());
  return c;
}

void writeCamera(const CameraMsg& c, OrderedJson& out) {
  out["view"] = toString(c.view);
  out["eye"] = c.eye;
  out["target"] = c.target;
  out["up"] = c.up;
  out["projection"] = c.orthographic ? "orthographic" : "perspective";
  out["fov_y_deg"] = c.fovYDeg;
  out["ortho_height"] = c.orthoHeight;
}

}  // namespace volstream::protocol::detail
