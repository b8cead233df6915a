#include <volstream/render/transfer_function.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <volstream/codec/check.h>
#include <volstream/render/errc.h>

#include "embedded_files.h"

namespace volstream::render {
namespace {

[[noreturn]] void fail(const std::string& message) {
  throw Error(Errc::kBadTransferFunction, message);
}

std::uint64_t fnv1a(const void* data, std::size_t size, std::uint64_t h) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < size; ++i) h = (h ^ p[i]) * 0x100000001B3ull;
  return h;
}

}  // namespace

TransferFunction TransferFunction::fromPoints(std::vector<TfPoint> points, int resolution,
                                              std::optional<std::pair<double, double>> domain) {
  if (points.empty()) fail("a transfer function needs at least one point");
  if (resolution < kMinResolution || resolution > kMaxResolution)
    fail(fmt::format("resolution {} is outside [{}, {}]", resolution, kMinResolution,
                     kMaxResolution));
  if (domain && !(std::isfinite(domain->first) && std::isfinite(domain->second) &&
                  domain->first < domain->second))
    fail(fmt::format("domain [{}, {}] must be finite with lo < hi", domain->first, domain->second));
  for (std::size_t i = 0; i < points.size(); ++i) {
    const TfPoint& p = points[i];
    if (!(p.x >= 0 && p.x <= 1)) fail(fmt::format("point {}: x = {} is outside [0, 1]", i, p.x));
    if (i > 0 && p.x < points[i - 1].x)
      fail(fmt::format("point {}: x = {} is smaller than the previous point's", i, p.x));
    for (double c : p.rgba)
      if (!(c >= 0 && c <= 1))
        fail(fmt::format("point {}: rgba component {} is outside [0, 1]", i, c));
  }
  TransferFunction tf;
  tf.domain_ = domain;
  tf.table_.resize(std::size_t(resolution));
  std::size_t seg = 0;
  for (int i = 0; i < resolution; ++i) {
    const double x = double(i) / double(resolution - 1);
    while (seg + 1 < points.size() && points[seg + 1].x <= x) ++seg;
    std::array<double, 4> v;
    if (x <= points.front().x)
      v = points.front().rgba;
    else if (seg + 1 >= points.size())
      v = points.back().rgba;
    else {
      const TfPoint &a = points[seg], &b = points[seg + 1];
      const double w = b.x > a.x ? (x - a.x) / (b.x - a.x) : 1.0;
      for (int c = 0; c < 4; ++c) v[c] = a.rgba[c] + w * (b.rgba[c] - a.rgba[c]);
    }
    for (int c = 0; c < 4; ++c) tf.table_[std::size_t(i)][c] = float(v[c]);
  }
  tf.finish();
  return tf;
}

void TransferFunction::finish() {
  visiblePrefix_.assign(table_.size() + 1, 0);
  for (std::size_t i = 0; i < table_.size(); ++i)
    visiblePrefix_[i + 1] = visiblePrefix_[i] + (table_[i][3] > 0 ? 1 : 0);
  std::uint64_t h = 0xCBF29CE484222325ull;
  h = fnv1a(table_.data(), table_.size() * sizeof(table_[0]), h);
  if (domain_) {
    h = fnv1a(&domain_->first, sizeof(double), h);
    h = fnv1a(&domain_->second, sizeof(double), h);
  }
  revision_ = h;
}

TransferFunction TransferFunction::withDomain(std::pair<double, double> fallback) const {
  TransferFunction tf = *this;
  if (!tf.domain_) {
    // A constant volume has lo == hi: widen so that normalise() stays finite.
    if (!(fallback.second > fallback.first)) fallback.second = fallback.first + 1;
    tf.domain_ = fallback;
    tf.finish();
  }
  return tf;
}

std::pair<double, double> TransferFunction::resolvedDomain() const {
  VS_CHECK(domain_.has_value());
  return *domain_;
}

double TransferFunction::normalise(double value) const {
  const auto [lo, hi] = resolvedDomain();
  return (value - lo) / (hi - lo);
}

std::array<double, 4> TransferFunction::sample(double t) const {
  const double f = std::clamp(t, 0.0, 1.0) * double(table_.size() - 1);
  const std::size_t i0 = std::min(std::size_t(f), table_.size() - 2);
  const double w = f - double(i0);
  std::array<double, 4> out;
  for (int c = 0; c < 4; ++c)
    out[c] = double(table_[i0][c]) + w * (double(table_[i0 + 1][c]) - double(table_[i0][c]));
  return out;
}

bool TransferFunction::anyVisible(double vmin, double vmax) const {
  if (std::isnan(vmin) || std::isnan(vmax)) return true;
  const double n = double(table_.size() - 1);
  const double f0 = std::clamp(normalise(std::min(vmin, vmax)), 0.0, 1.0) * n;
  const double f1 = std::clamp(normalise(std::max(vmin, vmax)), 0.0, 1.0) * n;
  // Every entry that linear interpolation between f0 and f1 reads.
  const std::size_t lo = std::size_t(std::floor(f0));
  const std::size_t hi = std::min(std::size_t(std::ceil(f1)), table_.size() - 1);
  return visiblePrefix_[hi + 1] - visiblePrefix_[lo] > 0;
}

TransferFunction TransferFunction::parseJson(std::string_view text, const std::string& what) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    fail(fmt::format("{}: not valid JSON: {}", what, e.what()));
  }
  if (!j.is_object()) fail(what + ": a transfer function must be a JSON object");
  static constexpr const char* kAccepted = "description, domain, resolution, points";
  int resolution = 256;
  std::optional<std::pair<double, double>> domain;
  std::vector<TfPoint> points;
  bool havePoints = false;
  for (const auto& [key, value] : j.items()) {
    if (key == "description") {
      if (!value.is_string()) fail(fmt::format("{}: \"description\" must be a string", what));
    } else if (key == "resolution") {
      if (!value.is_number_integer())
        fail(fmt::format("{}: \"resolution\" must be an integer", what));
      resolution = value.get<int>();
    } else if (key == "domain") {
      if (!value.is_array() || value.size() != 2 || !value[0].is_number() || !value[1].is_number())
        fail(fmt::format("{}: \"domain\" must be [lo, hi]", what));
      domain = std::pair{value[0].get<double>(), value[1].get<double>()};
    } else if (key == "points") {
      if (!value.is_array()) fail(fmt::format("{}: \"points\" must be an array", what));
      havePoints = true;
      for (std::size_t i = 0; i < value.size(); ++i) {
        const auto& p = value[i];
        if (!p.is_object()) fail(fmt::format("{}: points[{}] must be an object", what, i));
        TfPoint tp;
        bool haveX = false, haveRgba = false;
        for (const auto& [pk, pv] : p.items()) {
          if (pk == "x") {
            if (!pv.is_number()) fail(fmt::format("{}: points[{}].x must be a number", what, i));
            tp.x = pv.get<double>();
            haveX = true;
          } else if (pk == "rgba") {
            if (!pv.is_array() || pv.size() != 4)
              fail(fmt::format("{}: points[{}].rgba must be [r, g, b, a]", what, i));
            for (int c = 0; c < 4; ++c) {
              if (!pv[std::size_t(c)].is_number())
                fail(fmt::format("{}: points[{}].rgba must hold numbers", what, i));
              tp.rgba[std::size_t(c)] = pv[std::size_t(c)].get<double>();
            }
            haveRgba = true;
          } else {
            fail(
                fmt::format("{}: points[{}]: unknown key \"{}\" (accepted: x, rgba)", what, i, pk));
          }
        }
        if (!haveX || !haveRgba)
          fail(fmt::format("{}: points[{}] needs \"x\" and \"rgba\"", what, i));
        points.push_back(tp);
      }
    } else {
      fail(fmt::format("{}: unknown key \"{}\" (accepted: {})", what, key, kAccepted));
    }
  }
  if (!havePoints) fail(what + ": \"points\" is required");
  try {
    return fromPoints(std::move(points), resolution, domain);
  } catch (const Error& e) {
    fail(fmt::format("{}: {}", what, e.what()));
  }
}

TransferFunctionPresets TransferFunctionPresets::builtin() {
  TransferFunctionPresets presets;
  for (const auto& file : embedded::tfPresets()) {
    std::string name(file.name);
    if (name.ends_with(".json")) name.resize(name.size() - 5);
    presets.add(std::move(name), file.text);
  }
  return presets;
}

void TransferFunctionPresets::add(std::string name, std::string_view json) {
  TransferFunction tf = TransferFunction::parseJson(json, "preset " + name);
  for (auto& [n, existing] : presets_)
    if (n == name) {
      existing = std::move(tf);
      return;
    }
  presets_.emplace_back(std::move(name), std::move(tf));
}

const TransferFunction* TransferFunctionPresets::find(std::string_view name) const {
  for (const auto& [n, tf] : presets_)
    if (n == name) return &tf;
  return nullptr;
}

std::vector<std::string> TransferFunctionPresets::names() const {
  std::vector<std::string> out;
  for (const auto& [n, tf] : presets_) out.push_back(n);
  std::sort(out.begin(), out.end());
  return out;
}

TransferFunction loadTransferFunction(const std::string& presetOrPath,
                                      const TransferFunctionPresets& presets) {
  if (const TransferFunction* tf = presets.find(presetOrPath)) return *tf;
  std::error_code ec;
  if (!std::filesystem::is_regular_file(presetOrPath, ec)) {
    std::string list;
    for (const auto& n : presets.names()) list += (list.empty() ? "" : ", ") + n;
    throw Error(
        Errc::kUnknownPreset,
        fmt::format("--tf {}: neither a preset ({}) nor a readable file", presetOrPath, list));
  }
  std::ifstream in(presetOrPath);
  std::stringstream s;
  s << in.rdbuf();
  if (!in) fail(presetOrPath + ": cannot read");
  return TransferFunction::parseJson(s.str(), presetOrPath);
}

}  // namespace volstream::render
