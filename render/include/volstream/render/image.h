// RGBA float images (premultiplied, row 0 at the top) and their comparison.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace volstream::render {

/// Premultiplied RGBA in [0, 1], row-major, row 0 at the top (the order PNG writes).
struct Image {
  int width = 0, height = 0;
  std::vector<float> rgba;  ///< width * height * 4

  Image() = default;
  Image(int w, int h) : width(w), height(h), rgba(std::size_t(w) * std::size_t(h) * 4, 0.0f) {}
  float* pixel(int x, int y) {
    return &rgba[(std::size_t(y) * std::size_t(width) + std::size_t(x)) * 4];
  }
  const float* pixel(int x, int y) const {
    return &rgba[(std::size_t(y) * std::size_t(width) + std::size_t(x)) * 4];
  }
  /// 8-bit RGBA, rounded and clamped (what a PNG of this image holds).
  std::vector<std::uint8_t> toRgba8() const;
};

/// Differences between two images of the same size, over all four channels.
struct ImageDiff {
  double psnr = 0;      ///< dB, peak 1.0; +inf for identical images
  double rmse = 0;      ///< root mean squared error, in [0, 1] units
  double maxError = 0;  ///< largest absolute channel difference, in [0, 1] units
  /// "PSNR 41.2 dB, max error 0.0123 (3.1/255)".
  std::string toString() const;
};

/// Throws Error(kImageMismatch) when the sizes differ.
ImageDiff compareImages(const Image& a, const Image& b);

/// Fraction of pixels with alpha above `threshold` (coverage; "no holes" tests).
double coverage(const Image& image, float threshold = 1e-3f);

/// `image` (premultiplied) composited over a background of straight colour
/// rgb and opacity a: out = image + (1 - image.a) * (rgb * a, a).
Image compositeOver(const Image& image, const std::array<float, 4>& background);

/// The per-channel mean of frames of one size (jittered frames of a still
/// camera, ch. 20: the mean converges to the integral). Float images or RGBA8
/// buffers; `add` of another size starts again.
class FrameAccumulator {
 public:
  void add(const Image& image);
  void add(const std::vector<std::uint8_t>& rgba8, int width, int height);
  void reset();
  int count() const { return count_; }
  /// The mean so far (an empty image when nothing was added).
  Image mean() const;
  /// The mean as RGBA8, rounded to nearest.
  std::vector<std::uint8_t> mean8() const;

 private:
  int width_ = 0, height_ = 0, count_ = 0;
  std::vector<double> sum_;
};

}  // namespace volstream::render
