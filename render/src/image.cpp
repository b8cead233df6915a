#include <volstream/render/image.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include <volstream/render/errc.h>

namespace volstream::render {

std::vector<std::uint8_t> Image::toRgba8() const {
  std::vector<std::uint8_t> out(rgba.size());
  for (std::size_t i = 0; i < rgba.size(); ++i)
    out[i] = std::uint8_t(std::lround(std::clamp(rgba[i], 0.0f, 1.0f) * 255.0f));
  return out;
}

std::string ImageDiff::toString() const {
  return fmt::format("PSNR {:.2f} dB, max error {:.4f} ({:.1f}/255)", psnr, maxError,
                     maxError * 255.0);
}

ImageDiff compareImages(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height)
    throw Error(Errc::kImageMismatch, fmt::format("cannot compare a {}x{} image with a {}x{} one",
                                                  a.width, a.height, b.width, b.height));
  double sum = 0, maxErr = 0;
  for (std::size_t i = 0; i < a.rgba.size(); ++i) {
    const double d = double(a.rgba[i]) - double(b.rgba[i]);
    sum += d * d;
    maxErr = std::max(maxErr, std::abs(d));
  }
  ImageDiff diff;
  const double mse = a.rgba.empty() ? 0.0 : sum / double(a.rgba.size());
  diff.rmse = std::sqrt(mse);
  diff.maxError = maxErr;
  diff.psnr = mse > 0 ? 10.0 * std::log10(1.0 / mse) : std::numeric_limits<double>::infinity();
  return diff;
}

double coverage(const Image& image, float threshold) {
  const std::size_t n = std::size_t(image.width) * std::size_t(image.height);
  if (n == 0) return 0;
  std::size_t covered = 0;
  for (std::size_t i = 0; i < n; ++i) covered += image.rgba[i * 4 + 3] > threshold ? 1 : 0;
  return double(covered) / double(n);
}

Image compositeOver(const Image& image, const std::array<float, 4>& background) {
  Image out = image;
  const float bg[4] = {background[0] * background[3], background[1] * background[3],
                       background[2] * background[3], background[3]};
  for (std::size_t i = 0; i < out.rgba.size(); i += 4) {
    const float t = 1.0f - image.rgba[i + 3];
    for (std::size_t c = 0; c < 4; ++c) out.rgba[i + c] = image.rgba[i + c] + t * bg[c];
  }
  return out;
}

void FrameAccumulator::add(const Image& image) {
  if (image.width != width_ || image.height != height_ || count_ == 0) {
    width_ = image.width;
    height_ = image.height;
    count_ = 0;
    sum_.assign(image.rgba.size(), 0.0);
  }
  for (std::size_t i = 0; i < sum_.size(); ++i) sum_[i] += image.rgba[i];
  ++count_;
}

void FrameAccumulator::add(const std::vector<std::uint8_t>& rgba8, int width, int height) {
  if (width != width_ || height != height_ || count_ == 0) {
    width_ = width;
    height_ = height;
    count_ = 0;
    sum_.assign(rgba8.size(), 0.0);
  }
  for (std::size_t i = 0; i < sum_.size() && i < rgba8.size(); ++i)
    sum_[i] += double(rgba8[i]) / 255.0;
  ++count_;
}

void FrameAccumulator::reset() {
  count_ = 0;
  sum_.clear();
}

Image FrameAccumulator::mean() const {
  if (count_ == 0) return {};
  Image out(width_, height_);
  for (std::size_t i = 0; i < sum_.size(); ++i) out.rgba[i] = float(sum_[i] / count_);
  return out;
}

std::vector<std::uint8_t> FrameAccumulator::mean8() const {
  std::vector<std::uint8_t> out(sum_.size());
  for (std::size_t i = 0; i < sum_.size(); ++i)
    out[i] = std::uint8_t(std::clamp(std::lround(sum_[i] / count_ * 255.0), 0l, 255l));
  return out;
}

}  // namespace volstream::render
