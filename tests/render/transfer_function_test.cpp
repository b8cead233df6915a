// Transfer functions: table construction, the visibility query behind
// empty-space culling, the JSON format and its errors, the built-in presets.
#include <volstream/render/transfer_function.h>

#include <random>

#include <gtest/gtest.h>

#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

TransferFunction step(double at) {
  return TransferFunction::fromPoints(
      {{0, {0, 0, 0, 0}}, {at, {1, 1, 1, 0}}, {at + 0.01, {1, 1, 1, 1}}}, 256, std::pair{0.0, 1.0});
}

template <typename F>
void expectError(Errc code, const std::string& needle, F&& f) {
  try {
    f();
    ADD_FAILURE() << "no error; expected one containing '" << needle << "'";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), code) << e.what();
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(TransferFunction, InterpolatesBetweenPoints) {
  const auto tf = TransferFunction::fromPoints({{0, {0, 0, 0, 0}}, {1, {1, 0.5, 0, 1}}}, 3,
                                               std::pair{0.0, 10.0});
  ASSERT_EQ(tf.resolution(), 3);
  EXPECT_FLOAT_EQ(tf.table()[1][0], 0.5f);
  EXPECT_FLOAT_EQ(tf.table()[1][1], 0.25f);
  EXPECT_DOUBLE_EQ(tf.normalise(5.0), 0.5);
  EXPECT_NEAR(tf.sample(0.25)[3], 0.25, 1e-7);
  EXPECT_NEAR(tf.sample(2.0)[0], 1.0, 1e-7);  // clamped
}

TEST(TransferFunction, AnyVisibleNeverMissesAVisibleValue) {
  const auto tf = step(0.6);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-0.2, 1.2);
  for (int n = 0; n < 5000; ++n) {
    double a = u(rng), b = u(rng);
    if (a > b) std::swap(a, b);
    bool visible = false;
    for (int s = 0; s <= 200 && !visible; ++s)
      visible = tf.sample(tf.normalise(a + (b - a) * s / 200.0))[3] > 0;
    if (visible) {
      ASSERT_TRUE(tf.anyVisible(a, b)) << a << " " << b;
    }
  }
  EXPECT_FALSE(tf.anyVisible(0.0, 0.5));
  EXPECT_TRUE(tf.anyVisible(0.5, 0.7));
  EXPECT_TRUE(tf.anyVisible(0.9, 0.9));
}

TEST(TransferFunction, DefaultDomainBindsLater) {
  const auto tf = TransferFunction::fromPoints({{0, {0, 0, 0, 0}}, {1, {1, 1, 1, 1}}});
  EXPECT_FALSE(tf.domain());
  const auto bound = tf.withDomain({10, 20});
  EXPECT_DOUBLE_EQ(bound.normalise(15), 0.5);
  EXPECT_NE(bound.revision(), tf.revision());
  const auto constant = tf.withDomain({3, 3});  // a constant volume stays finite
  EXPECT_TRUE(std::isfinite(constant.normalise(3)));
}

TEST(TransferFunction, ParsesJson) {
  const auto tf = TransferFunction::parseJson(
      R"({"description": "d", "domain": [0, 100], "resolution": 16,
          "points": [{"x": 0, "rgba": [0, 0, 0, 0]}, {"x": 1, "rgba": [1, 1, 1, 0.5]}]})",
      "test.json");
  EXPECT_EQ(tf.resolution(), 16);
  EXPECT_DOUBLE_EQ(tf.resolvedDomain().second, 100.0);
  EXPECT_FLOAT_EQ(tf.table().back()[3], 0.5f);
}

TEST(TransferFunction, ReportsUnknownKeysByName) {
  expectError(Errc::kBadTransferFunction, "unknown key \"colour\"", [] {
    TransferFunction::parseJson(R"({"colour": 1, "points": [{"x": 0, "rgba": [0,0,0,0]}]})",
                                "tf.json");
  });
  expectError(Errc::kBadTransferFunction, "points[0]: unknown key \"alpha\"", [] {
    TransferFunction::parseJson(R"({"points": [{"x": 0, "rgba": [0,0,0,0], "alpha": 1}]})",
                                "tf.json");
  });
}

TEST(TransferFunction, RejectsBadInput) {
  expectError(Errc::kBadTransferFunction, "not valid JSON",
              [] { TransferFunction::parseJson("{", "a.json"); });
  expectError(Errc::kBadTransferFunction, "\"points\" is required",
              [] { TransferFunction::parseJson("{}", "a.json"); });
  expectError(Errc::kBadTransferFunction, "outside [0, 1]", [] {
    TransferFunction::parseJson(R"({"points": [{"x": 0, "rgba": [0,0,0,2]}]})", "a.json");
  });
  expectError(Errc::kBadTransferFunction, "smaller than the previous", [] {
    TransferFunction::parseJson(
        R"({"points": [{"x": 0.5, "rgba": [0,0,0,0]}, {"x": 0.2, "rgba": [0,0,0,0]}]})", "a.json");
  });
  expectError(Errc::kBadTransferFunction, "resolution", [] {
    TransferFunction::parseJson(R"({"resolution": 1, "points": [{"x": 0, "rgba": [0,0,0,0]}]})",
                                "a.json");
  });
  expectError(Errc::kBadTransferFunction, "domain", [] {
    TransferFunction::parseJson(R"({"domain": [5, 5], "points": [{"x": 0, "rgba": [0,0,0,0]}]})",
                                "a.json");
  });
}

TEST(TransferFunctionPresets, BuiltinPresetsParse) {
  const auto presets = TransferFunctionPresets::builtin();
  const auto names = presets.names();
  EXPECT_GE(names.size(), 4u);
  for (const char* name : {"bone", "cloud", "grayscale", "shepp-logan"})
    EXPECT_TRUE(presets.find(name)) << name;
}

TEST(TransferFunctionPresets, UnknownPresetListsTheKnownOnes) {
  const auto presets = TransferFunctionPresets::builtin();
  expectError(Errc::kUnknownPreset, "grayscale",
              [&] { loadTransferFunction("no-such-tf", presets); });
}

}  // namespace
}  // namespace volstream::render
