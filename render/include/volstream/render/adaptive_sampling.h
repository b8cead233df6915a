// Adaptive sampling (course notes ch. 20, "Adaptive Sampling", and the
// ray-casting part's section on it): a ray step per sub-block of a brick,
// longer where the classified field is homogeneous, the base step where it is
// not. What decides it is what the scene needs: how fast the data changes in
// the sub-block (subBlockVariation, per uploaded brick) times how fast the
// transfer function, as the ray caster classifies a sample, changes over the
// sub-block's value range (ClassificationVariation, per transfer function):
// their product bounds how much one classified sample (premultiplied colour
// and opacity for the base step) can differ from the next, and so does the
// transfer function's total variation over the range (the tighter of the two
// is used: noisy data under a nearly flat stretch). A sub-block whose
// value range maps to one table entry, or whose data is constant, gets the
// longest step whatever the tolerance (> 0); a boundary the base step.
//
// The renderer recomputes the steps exactly when it re-classifies the
// sub-block masks: a slot uploaded anew, or this view's transfer function,
// step or tolerance changed.
#pragma once

#include <array>
#include <cstddef>
#include <span>
#include <utility>
#include <vector>

namespace volstream::render {

/// Sub-block steps are 2^k base steps, k in [0, kMaxStepLog2] (two bits per
/// sub-block in the ray caster's step buffer).
inline constexpr int kMaxStepLog2 = 3;

/// The largest change, per unit of normalised transfer-function position, of
/// a classification table's entries (any channel) over a range of entries, in
/// O(1) per query (a sparse table of maxima).
class ClassificationVariation {
 public:
  ClassificationVariation() = default;
  /// `table`: at least 2 entries, entry i at normalised position i / (N - 1),
  /// read by nearest entry as the ray caster does.
  explicit ClassificationVariation(std::span<const std::array<float, 4>> table);

  /// For normalised positions x0 <= x1 (clamped to [0, 1]) and their nearest
  /// entries i0 <= i1: the largest |table[j + 1][c] - table[j][c]| * (N - 1)
  /// over j in [i0, i1), c in RGBA; 0 when i0 == i1 (every value in the range
  /// classifies alike).
  double maxSlope(double x0, double x1) const;
  /// The sum over the same pairs of max_c |table[j + 1][c] - table[j][c]|: at
  /// least how far apart any two entries in the range are, in any channel.
  double totalVariation(double x0, double x1) const;

  std::size_t size() const { return n_; }

 private:
  std::size_t n_ = 0;
  // levels_[k][j]: the largest slope of the entry pairs j .. j + 2^k - 1.
  std::vector<std::vector<float>> levels_;
  std::vector<double> prefix_;  // prefix_[j]: the variation of the pairs before entry j
  std::pair<std::size_t, std::size_t> entries(double x0, double x1) const;
};

/// The step exponent k (step 2^k base steps) of a sub-block whose classified
/// sample changes by at most `changePerStep` per base step: the largest
/// k <= kMaxStepLog2 with 2^k * changePerStep < tolerance (the change between
/// consecutive samples of the longer step stays under the tolerance). 0 when
/// tolerance <= 0 (the fixed step) or changePerStep is NaN or infinite.
int adaptiveStepLog2(double changePerStep, double tolerance);

}  // namespace volstream::render
