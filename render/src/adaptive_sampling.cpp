#include <volstream/render/adaptive_sampling.h>

#include <algorithm>
#include <cmath>

#include <volstream/codec/check.h>

namespace volstream::render {

ClassificationVariation::ClassificationVariation(std::span<const std::array<float, 4>> table)
    : n_(table.size()) {
  VS_CHECK_GE(n_, std::size_t{2});
  const double perUnit = double(n_ - 1);
  std::vector<float> slopes(n_ - 1);
  prefix_.assign(n_, 0.0);
  for (std::size_t j = 0; j + 1 < n_; ++j) {
    double m = 0;
    for (std::size_t c = 0; c < 4; ++c)
      m = std::max(m, std::abs(double(table[j + 1][c]) - double(table[j][c])));
    slopes[j] = float(m * perUnit);
    prefix_[j + 1] = prefix_[j] + m;
  }
  levels_.push_back(std::move(slopes));
  for (std::size_t width = 2; width <= n_ - 1; width *= 2) {
    const std::vector<float>& prev = levels_.back();
    std::vector<float> next(n_ - width);
    for (std::size_t j = 0; j < next.size(); ++j) next[j] = std::max(prev[j], prev[j + width / 2]);
    levels_.push_back(std::move(next));
  }
}

std::pair<std::size_t, std::size_t> ClassificationVariation::entries(double x0, double x1) const {
  VS_CHECK_GE(n_, std::size_t{2});
  auto entry = [&](double x) {
    // (NaN clamps to NaN: entry 0.)
    const double c = std::clamp(x, 0.0, 1.0);
    return c >= 0 ? std::size_t(c * double(n_ - 1) + 0.5) : std::size_t{0};
  };
  return {entry(std::min(x0, x1)), entry(std::max(x0, x1))};
}

double ClassificationVariation::totalVariation(double x0, double x1) const {
  const auto [i0, i1] = entries(x0, x1);
  return i1 > i0 ? prefix_[i1] - prefix_[i0] : 0.0;
}

double ClassificationVariation::maxSlope(double x0, double x1) const {
  const auto [i0, i1] = entries(x0, x1);
  if (i1 <= i0) return 0.0;
  // Pairs [i0, i1): two overlapping power-of-two windows.
  const std::size_t count = i1 - i0;
  std::size_t k = 0;
  while ((std::size_t{2} << k) <= count) ++k;
  const std::size_t width = std::size_t{1} << k;
  return std::max(levels_[k][i0], levels_[k][i1 - width]);
}

int adaptiveStepLog2(double changePerStep, double tolerance) {
  if (!(tolerance > 0) || !std::isfinite(changePerStep)) return 0;
  int k = 0;
  while (k < kMaxStepLog2 && std::ldexp(changePerStep, k + 1) < tolerance) ++k;
  return k;
}

}  // namespace volstream::render
