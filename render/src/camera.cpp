#include <volstream/render/camera.h>

#include <array>
#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <volstream/render/errc.h>

namespace volstream::render {

std::string Vec3::toString() const {
  return fmt::format("({:g}, {:g}, {:g})", x, y, z);
}

std::string Camera::toString() const {
  if (projection == Projection::kOrthographic)
    return fmt::format("orthographic eye {} target {} up {} height {:g}", eye.toString(),
                       target.toString(), up.toString(), orthoHeight);
  return fmt::format("perspective eye {} target {} up {} fov {:g}", eye.toString(),
                     target.toString(), up.toString(), fovYDegrees);
}

CameraFrame::CameraFrame(const Camera& camera, int width, int height)
    : camera_(camera), width_(width), height_(height) {
  if (width <= 0 || height <= 0)
    throw Error(Errc::kInvalidArgument,
                fmt::format("image size {}x{} must be positive", width, height));
  if (!camera.eye.finite() || !camera.target.finite() || !camera.up.finite())
    throw Error(Errc::kBadCamera,
                "camera has a non-finite eye, target or up vector: " + camera.toString());
  const Vec3 view = camera.target - camera.eye;
  const double viewLength = length(view);
  if (!(viewLength > 0) || !std::isfinite(viewLength))
    throw Error(Errc::kBadCamera, "camera eye and target coincide: " + camera.toString());
  const double upLength = length(camera.up);
  if (!(upLength > 0))
    throw Error(Errc::kBadCamera, "camera up vector is zero: " + camera.toString());
  forward_ = view * (1.0 / viewLength);
  const Vec3 side = cross(forward_, camera.up * (1.0 / upLength));
  // An up vector (anti)parallel to the view direction leaves the roll undefined.
  if (length(side) < 1e-9)
    throw Error(Errc::kBadCamera,
                "camera up vector is parallel to the view direction: " + camera.toString());
  right_ = normalize(side);
  up_ = cross(right_, forward_);
  const double aspect = double(width) / double(height);
  if (camera.projection == Projection::kPerspective) {
    if (!std::isfinite(camera.fovYDegrees) || !(camera.fovYDegrees > 0) ||
        !(camera.fovYDegrees < 180))
      throw Error(Errc::kBadCamera,
                  fmt::format("camera fov_y_deg {} is outside (0, 180)", camera.fovYDegrees));
    const double tanHalf = std::tan(camera.fovYDegrees * std::numbers::pi / 360.0);
    rightScaled_ = right_ * (tanHalf * aspect);
    upScaled_ = up_ * tanHalf;
  } else {
    if (!std::isfinite(camera.orthoHeight) || !(camera.orthoHeight > 0))
      throw Error(Errc::kBadCamera,
                  fmt::format("camera ortho_height {} must be positive", camera.orthoHeight));
    rightScaled_ = right_ * (0.5 * camera.orthoHeight * aspect);
    upScaled_ = up_ * (0.5 * camera.orthoHeight);
  }
}

Ray CameraFrame::ray(double px, double py) const {
  const double u = 2.0 * px / width_ - 1.0;
  const double v = 1.0 - 2.0 * py / height_;
  if (orthographic()) return {camera_.eye + rightScaled_ * u + upScaled_ * v, forward_};
  return {camera_.eye, normalize(forward_ + rightScaled_ * u + upScaled_ * v)};
}

double CameraFrame::pixelSizeAt(double distance) const {
  const double planeHeight = 2.0 * length(upScaled_);
  return orthographic() ? planeHeight / height_ : planeHeight * distance / height_;
}

bool CameraFrame::mayBeVisible(const Box3& box) const {
  std::array<Vec3, 8> corners;
  for (int c = 0; c < 8; ++c)
    corners[c] = {(c & 1) ? box.hi.x : box.lo.x, (c & 2) ? box.hi.y : box.lo.y,
                  (c & 4) ? box.hi.z : box.lo.z};
  // Each plane: inside where dot(n, p - origin) >= offset. The box is outside
  // when all eight corners are outside one plane.
  auto outside = [&](const Vec3& n, double offset) {
    for (const Vec3& c : corners)
      if (dot(n, c - camera_.eye) >= offset) return false;
    return true;
  };
  if (outside(forward_, 0)) return false;
  const Vec3 r = normalize(rightScaled_), u = normalize(upScaled_);
  if (orthographic()) {
    const double hw = length(rightScaled_), hh = length(upScaled_);
    return !(outside(r * -1.0, -hw) || outside(r, -hw) || outside(u * -1.0, -hh) ||
             outside(u, -hh));
  }
  // Side planes through the eye, normals pointing into the frustum.
  const Vec3 edges[4] = {forward_ + rightScaled_, forward_ - rightScaled_, forward_ + upScaled_,
                         forward_ - upScaled_};
  const Vec3 normals[4] = {cross(edges[0], u), cross(u, edges[1]), cross(r, edges[2]),
                           cross(edges[3], r)};
  for (const Vec3& n : normals)
    if (outside(dot(n, forward_) >= 0 ? n : n * -1.0, 0)) return false;
  return true;
}

namespace {

Vec3 readVec3(const nlohmann::json& j, const char* key, const std::string& what) {
  if (!j.is_array() || j.size() != 3 || !j[0].is_number() || !j[1].is_number() || !j[2].is_number())
    throw Error(Errc::kBadCamera,
                fmt::format("{}: \"{}\" must be an array of 3 numbers", what, key));
  return {j[0].get<double>(), j[1].get<double>(), j[2].get<double>()};
}

}  // namespace

Camera parseCameraJson(std::string_view text, const std::string& what) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    throw Error(Errc::kBadCamera, fmt::format("{}: not valid JSON: {}", what, e.what()));
  }
  if (!j.is_object()) throw Error(Errc::kBadCamera, what + ": a camera must be a JSON object");
  static constexpr const char* kAccepted = "projection, eye, target, up, fov_y_deg, ortho_height";
  Camera c;
  c.up = {0, 0, 1};
  bool haveEye = false, haveTarget = false;
  for (const auto& [key, value] : j.items()) {
    if (key == "projection") {
      const std::string p = value.is_string() ? value.get<std::string>() : "";
      if (p == "perspective")
        c.projection = Projection::kPerspective;
      else if (p == "orthographic")
        c.projection = Projection::kOrthographic;
      else
        throw Error(Errc::kBadCamera, fmt::format("{}: \"projection\" is {}; accepted: "
                                                  "\"perspective\", \"orthographic\"",
                                                  what, value.dump()));
    } else if (key == "eye") {
      c.eye = readVec3(value, "eye", what);
      haveEye = true;
    } else if (key == "target") {
      c.target = readVec3(value, "target", what);
      haveTarget = true;
    } else if (key == "up") {
      c.up = readVec3(value, "up", what);
    } else if (key == "fov_y_deg" || key == "ortho_height") {
      if (!value.is_number())
        throw Error(Errc::kBadCamera, fmt::format("{}: \"{}\" must be a number", what, key));
      (key == "fov_y_deg" ? c.fovYDegrees : c.orthoHeight) = value.get<double>();
    } else {
      throw Error(Errc::kBadCamera,
                  fmt::format("{}: unknown key \"{}\" (accepted: {})", what, key, kAccepted));
    }
  }
  if (!haveEye || !haveTarget)
    throw Error(Errc::kBadCamera, what + ": a camera needs \"eye\" and \"target\"");
  CameraFrame(c, 1, 1);  // validates: NaN, zero up, eye == target, fov
  return c;
}

Camera loadCameraFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw Error(Errc::kBadCamera, fmt::format("{}: cannot open camera file", path));
  std::stringstream s;
  s << in.rdbuf();
  return parseCameraJson(s.str(), path);
}

Camera orbitCamera(const Box3& box, int index, int count, double fovYDegrees,
                   double elevationDegrees) {
  const Vec3 centre = box.centre();
  const double radius = 0.5 * length(box.extent());
  const double halfFov = fovYDegrees * std::numbers::pi / 360.0;
  const double distance = radius / std::sin(halfFov);
  const double azimuth = 2.0 * std::numbers::pi * double(index) / double(std::max(count, 1));
  const double elevation = elevationDegrees * std::numbers::pi / 180.0;
  Camera c;
  c.projection = Projection::kPerspective;
  c.fovYDegrees = fovYDegrees;
  c.target = centre;
  c.up = {0, 0, 1};
  c.eye = centre + Vec3{std::cos(azimuth) * std::cos(elevation),
                        std::sin(azimuth) * std::cos(elevation), std::sin(elevation)} *
                       distance;
  return c;
}

}  // namespace volstream::render
