// Pre-integrated classification: segment integrals against a brute-force
// integration with 1e5 sub-steps (the stated and asserted bound), the limit
// s_front -> s_back, huge extinction, tiny and long steps, and the table.
#include <volstream/render/preintegration.h>

#include <chrono>
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

// The same model by brute force: n midpoint sub-steps, each post-classified
// with opacity correction (ch. 20) and composited front to back (eq. 5.1).
std::array<double, 4> bruteForce(const TransferFunction& tf, double sf, double sb, double length,
                                 int n = 100000) {
  std::array<double, 4> acc{0, 0, 0, 0};
  const double dt = length / n;
  for (int i = 0; i < n && acc[3] < 1 - 1e-17; ++i) {
    const double u = (i + 0.5) / n;
    const auto c = tf.sample(sf + u * (sb - sf));
    const double a = 1 - std::pow(1 - c[3], dt);
    const double w = (1 - acc[3]) * a;
    for (int k = 0; k < 3; ++k) acc[k] += w * c[k];
    acc[3] += w;
  }
  return acc;
}

double maxDiff(const std::array<double, 4>& a, const std::array<double, 4>& b) {
  double m = 0;
  for (int c = 0; c < 4; ++c) m = std::max(m, std::abs(a[c] - b[c]));
  return m;
}

TransferFunction ramp() {  // colour and opacity both vary
  return TransferFunction::fromPoints({{0.0, {0, 0, 0, 0}},
                                       {0.3, {0.2, 0.4, 1.0, 0.05}},
                                       {0.6, {1.0, 0.5, 0.1, 0.4}},
                                       {1.0, {1.0, 1.0, 1.0, 0.9}}},
                                      256, std::pair{0.0, 1.0});
}

TransferFunction stepTf() {  // an edge within one table entry
  return TransferFunction::fromPoints({{0.0, {0, 0, 0, 0}},
                                       {0.5, {0, 0, 0, 0}},
                                       {0.5, {1, 0.6, 0.2, 0.8}},
                                       {1.0, {1, 0.6, 0.2, 0.8}}},
                                      256, std::pair{0.0, 1.0});
}

TransferFunction opaqueTf() {  // opacity ~1 within a tenth of a reference step
  return TransferFunction::fromPoints(
      {{0.0, {0, 0, 0, 0}}, {0.2, {1, 0, 0, 0}}, {0.4, {0.2, 1, 0.3, 1.0}}, {1.0, {0, 0, 1, 1.0}}},
      256, std::pair{0.0, 1.0});
}

TransferFunction randomTf(unsigned seed) {  // a kink at every entry
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<TfPoint> points;
  for (int i = 0; i < 64; ++i)
    points.push_back({i / 63.0, {u(rng), u(rng), u(rng), u(rng) * u(rng)}});
  return TransferFunction::fromPoints(std::move(points), 64, std::pair{0.0, 1.0});
}

// The stated bound of the method against 1e5 brute-force sub-steps, max abs
// error of premultiplied rgba and opacity. Most of it is the brute force's
// own: where opacity reaches 1 its first sub-step takes the colour half a
// sub-step in (slope * 0.8 / 2e5 ~ 7e-6 for the opaque function).
constexpr double kMaxError = 1e-5;

TEST(SegmentIntegrator, MatchesBruteForceIntegrationWith1e5SubSteps) {
  const std::vector<std::pair<const char*, TransferFunction>> tfs = {
      {"ramp", ramp()}, {"step", stepTf()}, {"opaque", opaqueTf()}, {"random", randomTf(7)}};
  const std::vector<std::array<double, 2>> pairs = {
      {0.1, 0.9}, {0.9, 0.1},   {0.45, 0.55}, {0.55, 0.45}, {0.3, 0.3}, {0.0, 1.0},
      {0.5, 0.5}, {0.29, 0.61}, {0.7, 0.2},   {0.0, 0.0},   {1.0, 1.0}, {0.499, 0.501}};
  for (const auto& [name, tf] : tfs) {
    double worst = 0;
    const SegmentIntegrator integrator(tf);
    for (const auto& [sf, sb] : pairs)
      for (double length : {1.0 / 64, 0.5, 1.0, 2.0, 8.0}) {
        const auto exact = integrator.integrate(sf, sb, length);
        const auto brute = bruteForce(tf, sf, sb, length);
        const double e = maxDiff(exact, brute);
        worst = std::max(worst, e);
        EXPECT_LT(e, kMaxError) << name << " sf " << sf << " sb " << sb << " length " << length;
        for (double v : exact) EXPECT_TRUE(std::isfinite(v));
      }
    std::printf("%s: segment integral vs 1e5 sub-steps: max abs error %.3g\n", name, worst);
  }
}

TEST(SegmentIntegrator, EqualEndsGiveTheOpacityCorrectedSample) {
  const auto tf = ramp();
  const SegmentIntegrator integrator(tf);
  for (double s : {0.0, 0.15, 0.3, 0.47, 0.6, 0.99, 1.0})
    for (double length : {1.0 / 64, 0.5, 1.0, 2.0, 4.0}) {
      const auto c = tf.sample(s);
      const double a = 1 - std::pow(1 - c[3], length);
      const auto v = integrator.integrate(s, s, length);
      EXPECT_NEAR(v[3], a, 1e-7) << s << " " << length;  // float table entries
      for (int k = 0; k < 3; ++k) EXPECT_NEAR(v[k], c[k] * a, 1e-7) << s << " " << length;
    }
}

TEST(SegmentIntegrator, IsContinuousAsTheBackApproachesTheFront) {
  const auto tf = ramp();
  const SegmentIntegrator integrator(tf);
  for (double sf : {0.2, 0.3, 0.45}) {
    const auto diagonal = integrator.integrate(sf, sf, 1.0);
    for (int k = 1; k <= 16; ++k) {
      const double d = std::pow(10.0, -k);
      for (double sb : {sf + d, sf - d}) {
        const auto v = integrator.integrate(sf, sb, 1.0);
        for (double x : v) ASSERT_TRUE(std::isfinite(x)) << sf << " " << sb;
        // The TF's slope is at most ~3 per unit: the change is O(d).
        EXPECT_LT(maxDiff(v, diagonal), 4 * d + 1e-14) << sf << " " << sb;
      }
    }
  }
}

TEST(SegmentIntegrator, HugeExtinctionNeitherOverflowsNorExceedsOne) {
  const auto tf = TransferFunction::fromPoints({{0, {0.3, 0.6, 0.9, 1.0}}, {1, {1, 0, 0, 1.0}}},
                                               256, std::pair{0.0, 1.0});
  const SegmentIntegrator integrator(tf);
  for (double length : {1.0 / 64, 1.0, 1e3, 1e9, 1e300})
    for (const auto& [sf, sb] : std::vector<std::array<double, 2>>{{0, 1}, {1, 0}, {0.5, 0.5}}) {
      const auto v = integrator.integrate(sf, sb, length);
      for (double x : v) ASSERT_TRUE(std::isfinite(x)) << length;
      EXPECT_LE(v[3], 1.0);
      EXPECT_GT(v[3], 0.99998) << length;  // opaque within a 64th of a step
      // Opaque at once: the colour is the front value's.
      if (length >= 1) {
        for (int k = 0; k < 3; ++k) EXPECT_NEAR(v[k], tf.sample(sf)[k], 1e-6) << length;
      }
    }
}

TEST(SegmentIntegrator, TransparentFunctionGivesNothing) {
  const auto tf = TransferFunction::fromPoints({{0, {1, 1, 1, 0}}, {1, {1, 0, 1, 0}}}, 256,
                                               std::pair{0.0, 1.0});
  const SegmentIntegrator integrator(tf);
  for (double length : {1.0 / 64, 1.0, 100.0})
    EXPECT_EQ(maxDiff(integrator.integrate(0, 1, length), {0, 0, 0, 0}), 0.0);
}

TEST(SegmentIntegrator, KeepsOnlyTheKinksOfAPiecewiseLinearFunction) {
  // The ends, 0.3 * 255 = 76.5 (entries 76 and 77 both bend), 0.6 * 255 = 153.
  EXPECT_EQ(SegmentIntegrator(ramp()).kinkCount(), 5u);
  EXPECT_EQ(SegmentIntegrator(randomTf(3)).kinkCount(), 64u);
}

TEST(PreintegrationTable, EntriesAreTheSegmentIntegralsAndLookupIsBilinear) {
  const auto tf = ramp();
  const SegmentIntegrator integrator(tf);
  const auto table = PreintegrationTable::build(integrator, 1.0, 64, 2);
  ASSERT_EQ(table.entries().size(), 64u * 64u);
  for (int b = 0; b < 64; b += 9)
    for (int f = 0; f < 64; f += 7) {
      const auto v = integrator.integrate(f / 63.0, b / 63.0, 1.0);
      const auto& e = table.entries()[std::size_t(b) * 64 + std::size_t(f)];
      for (int c = 0; c < 4; ++c) EXPECT_NEAR(e[c], v[c], 1e-6);
      EXPECT_LT(maxDiff(table.lookup(f / 63.0, b / 63.0), v), 1e-6);
    }
  // Between entries: the bilinear mix of the four around.
  const auto mid = table.lookup(0.5 / 63.0, 0.5 / 63.0);
  double expect = 0;
  for (int i : {0, 1})
    for (int j : {0, 1}) expect += 0.25 * table.entries()[std::size_t(j) * 64 + std::size_t(i)][3];
  EXPECT_NEAR(mid[3], expect, 1e-7);
}

TEST(PreintegrationTable, RejectsBadSizesAndLengths) {
  const SegmentIntegrator integrator(ramp());
  EXPECT_THROW(PreintegrationTable::build(integrator, 1.0, 1), Error);
  EXPECT_THROW(PreintegrationTable::build(integrator, 1.0, 5000), Error);
  EXPECT_THROW(PreintegrationTable::build(integrator, 0.0, 16), Error);
  EXPECT_THROW(PreintegrationTable::build(integrator, NAN, 16), Error);
}

}  // namespace
}  // namespace volstream::render
