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

}  // namespace volstream::render
