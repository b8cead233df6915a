// 1D transfer functions (post-classification, course notes ch. 22: the scalar is
// filtered first, then classified), their JSON format, the preset registry and
// the "is anything visible in [min, max]" query behind empty-space culling
// (course notes ch. 6 "Empty-Space Skipping", ch. 50.2).
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace volstream::render {

/// A control point: normalised position x in [0, 1] over the domain, colour and
/// opacity. Opacity is per reference step: one level-0 voxel (the smallest
/// spacing) of ray length; other step lengths are opacity-corrected (ch. 20).
struct TfPoint {
  double x = 0;
  std::array<double, 4> rgba{};
};

/// A table of `resolution` RGBA entries; entry i sits at normalised position
/// i / (resolution - 1) and values in between are linearly interpolated (the
/// GPU's 1D linear texture filter does the same). Immutable.
class TransferFunction {
 public:
  static constexpr int kMinResolution = 2;
  static constexpr int kMaxResolution = 4096;  // fits any GL 4.5 1D texture

  /// Builds the table by linear interpolation between `points` (sorted by x;
  /// before the first / after the last point the end values hold). `domain`:
  /// the scalar range mapped to x = 0..1; nullopt means "the store's value
  /// range" (resolved by withDomain). Throws Error(kBadTransferFunction) for no
  /// points, unsorted or out-of-range x, components outside [0, 1], a bad
  /// resolution or an empty domain.
  static TransferFunction fromPoints(std::vector<TfPoint> points, int resolution = 256,
                                     std::optional<std::pair<double, double>> domain = {});

  /// Parses the JSON format documented in config/tf/README.md:
  ///   {"description": "...", "domain": [lo, hi], "resolution": 256,
  ///    "points": [{"x": 0.0, "rgba": [r, g, b, a]}, ...]}
  /// Unknown keys are errors naming the key and the accepted keys. `what` names
  /// the input (file or preset) in messages. Throws Error(kBadTransferFunction).
  static TransferFunction parseJson(std::string_view text, const std::string& what);

  int resolution() const { return int(table_.size()); }
  /// RGBA entries (colour not premultiplied, opacity per reference step).
  const std::vector<std::array<float, 4>>& table() const { return table_; }
  const std::optional<std::pair<double, double>>& domain() const { return domain_; }
  /// A copy whose domain is `domain` when this one has none (the default).
  TransferFunction withDomain(std::pair<double, double> fallback) const;
  /// The resolved domain (VS_CHECKs that there is one).
  std::pair<double, double> resolvedDomain() const;

  /// Normalised position of scalar `value` under the resolved domain (unclamped).
  double normalise(double value) const;
  /// The interpolated entry at normalised position t (clamped to [0, 1]), in double.
  std::array<double, 4> sample(double t) const;

  /// Whether any scalar in [vmin, vmax] (store units) can get non-zero opacity:
  /// a lookup in a prefix sum over "entry has alpha > 0" covering every table
  /// entry that interpolation between vmin and vmax touches. Conservative (may
  /// say visible for an invisible range, never the reverse). O(1).
  bool anyVisible(double vmin, double vmax) const;

  /// Changes whenever the table or domain differ (a content hash): a renderer
  /// recomputes its culling and re-uploads the table only when it changes.
  std::uint64_t revision() const { return revision_; }

 private:
  TransferFunction() = default;
  void finish();

  std::vector<std::array<float, 4>> table_;
  std::optional<std::pair<double, double>> domain_;
  std::vector<std::uint32_t> visiblePrefix_;  // visiblePrefix_[i] = #entries < i with alpha > 0
  std::uint64_t revision_ = 0;
};

/// Transfer functions by name. builtin() holds the presets of config/tf/, which
/// are embedded in the library at build time; tests may build their own.
class TransferFunctionPresets {
 public:
  static TransferFunctionPresets builtin();

  /// Adds (or replaces) a preset given as JSON text; parsed at once, so a bad
  /// preset throws Error(kBadTransferFunction) here.
  void add(std::string name, std::string_view json);
  /// The preset, or nullptr.
  const TransferFunction* find(std::string_view name) const;
  std::vector<std::string> names() const;

 private:
  std::vector<std::pair<std::string, TransferFunction>> presets_;
};

/// Resolves a --tf argument: a preset name of `presets`, else a path to a JSON
/// file. Throws Error(kUnknownPreset) listing the presets when it is neither,
/// or Error(kBadTransferFunction) for a bad file.
TransferFunction loadTransferFunction(const std::string& presetOrPath,
                                      const TransferFunctionPresets& presets);

}  // namespace volstream::render
