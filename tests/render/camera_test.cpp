// The camera model: validation (NaN, zero or parallel up, eye == target), JSON,
// ray setup and frustum culling.
#include <volstream/render/camera.h>

#include <cmath>

#include <gtest/gtest.h>

#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

Camera lookDownZ() {
  Camera c;
  c.eye = {0, 0, 10};
  c.target = {0, 0, 0};
  c.up = {0, 1, 0};
  return c;
}

void expectBadCamera(const Camera& c, const std::string& needle) {
  try {
    CameraFrame frame(c, 8, 8);
    ADD_FAILURE() << "accepted " << c.toString();
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kBadCamera);
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(Camera, RejectsImpossibleCameras) {
  Camera c = lookDownZ();
  c.eye.x = NAN;
  expectBadCamera(c, "non-finite");
  c = lookDownZ();
  c.up = {0, 0, 0};
  expectBadCamera(c, "up vector is zero");
  c = lookDownZ();
  c.up = {0, 0, 1};
  expectBadCamera(c, "parallel");
  c = lookDownZ();
  c.target = c.eye;
  expectBadCamera(c, "coincide");
  c = lookDownZ();
  c.fovYDegrees = 180;
  expectBadCamera(c, "fov");
  c = lookDownZ();
  c.projection = Projection::kOrthographic;
  c.orthoHeight = 0;
  expectBadCamera(c, "ortho_height");
}

TEST(Camera, CentreRayLooksAtTheTarget) {
  const CameraFrame frame(lookDownZ(), 4, 4);
  const Ray r = frame.ray(2, 2);
  EXPECT_NEAR(r.dir.z, -1.0, 1e-12);
  // Row 0 is the top: its rays point towards +up.
  EXPECT_GT(frame.ray(2, 0.5).dir.y, 0.0);
  EXPECT_GT(frame.ray(3.5, 2).dir.x, 0.0);  // right of centre is +x for up +y, looking down -z
}

TEST(Camera, OrthographicRaysAreParallel) {
  Camera c = lookDownZ();
  c.projection = Projection::kOrthographic;
  c.orthoHeight = 4;
  const CameraFrame frame(c, 4, 4);
  const Ray a = frame.ray(0.5, 0.5), b = frame.ray(3.5, 3.5);
  EXPECT_EQ(a.dir, b.dir);
  EXPECT_NEAR(a.origin.y - b.origin.y, 3.0, 1e-12);
  EXPECT_NEAR(frame.pixelSizeAt(123), 1.0, 1e-12);
}

TEST(Camera, FrustumCullsBoxesOutsideTheView) {
  const CameraFrame frame(lookDownZ(), 8, 8);
  EXPECT_TRUE(frame.mayBeVisible({{-1, -1, -1}, {1, 1, 1}}));
  EXPECT_FALSE(frame.mayBeVisible({{-1, -1, 11}, {1, 1, 12}}));            // behind the eye
  EXPECT_FALSE(frame.mayBeVisible({{50, -1, -1}, {52, 1, 1}}));            // far to the side
  EXPECT_TRUE(frame.mayBeVisible({{-100, -100, -100}, {100, 100, 100}}));  // eye inside
}

TEST(Camera, ParsesJsonAndReportsUnknownKeys) {
  const Camera c = parseCameraJson(
      R"({"projection": "orthographic", "eye": [1, 2, 3], "target": [0, 0, 0], "up": [0, 0, 1],
          "ortho_height": 7})",
      "cam.json");
  EXPECT_EQ(c.projection, Projection::kOrthographic);
  EXPECT_DOUBLE_EQ(c.orthoHeight, 7);
  EXPECT_EQ(c.eye, (Vec3{1, 2, 3}));
  try {
    parseCameraJson(R"({"eye": [1, 2, 3], "target": [0, 0, 0], "fov": 30})", "cam.json");
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("unknown key \"fov\""), std::string::npos) << e.what();
  }
  EXPECT_THROW(parseCameraJson(R"({"eye": [0, 0, 0], "target": [0, 0, 0]})", "cam.json"), Error);
  EXPECT_THROW(parseCameraJson(R"({"eye": [1, 2], "target": [0, 0, 0]})", "cam.json"), Error);
}

TEST(Camera, OrbitLooksAtTheBoxCentre) {
  const Box3 box{{0, 0, 0}, {10, 20, 30}};
  for (int i = 0; i < 4; ++i) {
    const Camera c = orbitCamera(box, i, 4);
    EXPECT_EQ(c.target, box.centre());
    EXPECT_NEAR(length(c.eye - box.centre()),
                0.5 * length(box.extent()) / std::sin(20 * M_PI / 180), 1e-9);
    EXPECT_NO_THROW(CameraFrame(c, 8, 8));
  }
}

}  // namespace
}  // namespace volstream::render
