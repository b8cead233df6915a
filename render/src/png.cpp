#include <volstream/render/png.h>

#include <algorithm>
#include <cmath>
#include <csetjmp>
#include <fstream>

#include <fmt/format.h>
#include <png.h>

#include <volstream/render/errc.h>

namespace volstream::render {
namespace {

struct PngWriteState {
  std::vector<std::uint8_t>* out;
  std::string error;
};

void pngWrite(png_structp png, png_bytep data, png_size_t length) {
  auto* state = static_cast<PngWriteState*>(png_get_io_ptr(png));
  state->out->insert(state->out->end(), data, data + length);
}

void pngFlush(png_structp) {}

[[noreturn]] void pngError(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngWriteState*>(png_get_error_ptr(png));
  state->error = message;
  png_longjmp(png, 1);
}

void pngWarning(png_structp, png_const_charp) {}

}  // namespace

std::vector<std::uint8_t> encodePng(std::span<const std::uint8_t> pixels, int width, int height,
                                    int channels, const PngOptions& options) {
  if (width <= 0 || height <= 0 || (channels != 3 && channels != 4) ||
      pixels.size() != std::size_t(width) * std::size_t(height) * std::size_t(channels))
    throw Error(Errc::kImageWrite,
                fmt::format("png: a buffer of {} bytes is not {}x{} pixels of {} channels",
                            pixels.size(), width, height, channels));
  std::vector<std::uint8_t> bytes;
  bytes.reserve(pixels.size() / 2);
  PngWriteState state{&bytes, {}};
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &state, pngError, pngWarning);
  if (!png) throw Error(Errc::kImageWrite, "libpng: cannot create a write struct");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    throw Error(Errc::kImageWrite, "libpng: cannot create an info struct");
  }
  // libpng reports errors by longjmp: nothing with a destructor may live
  // between setjmp and the calls below (the rows are plain pointers).
  const std::size_t stride = std::size_t(width) * std::size_t(channels);
  std::vector<png_const_bytep> rows(static_cast<std::size_t>(height));
  for (int y = 0; y < height; ++y) rows[std::size_t(y)] = pixels.data() + std::size_t(y) * stride;
  // volatile: it lives across setjmp (-Wclobbered).
  const volatile bool rgba = channels == 4 && options.keepAlpha;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    throw Error(Errc::kImageWrite, "libpng: " + state.error);
  }
  png_set_write_fn(png, &state, pngWrite, pngFlush);
  png_set_compression_level(png, std::clamp(options.compressionLevel, 0, 9));
  if (options.fastFilter) png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);
  png_set_IHDR(png, info, png_uint_32(width), png_uint_32(height), 8,
               rgba ? PNG_COLOR_TYPE_RGBA : PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_BASE, PNG_FILTER_TYPE_BASE);
  png_write_info(png, info);
  if (channels == 4 && !rgba) png_set_filler(png, 0, PNG_FILLER_AFTER);  // RGBX: drop the 4th byte
  png_write_rows(png, const_cast<png_bytepp>(rows.data()), png_uint_32(height));
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return bytes;
}

void writePngFile(const std::string& path, std::span<const std::uint8_t> pixels, int width,
                  int height, int channels, const PngOptions& options) {
  const std::vector<std::uint8_t> bytes = encodePng(pixels, width, height, channels, options);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  out.close();
  if (!out) throw Error(Errc::kImageWrite, fmt::format("{}: cannot write the PNG file", path));
}

std::vector<std::uint8_t> toStraightRgba8(const Image& image) {
  std::vector<std::uint8_t> out(image.rgba.size());
  const auto to8 = [](float v) {
    return std::uint8_t(std::lround(std::clamp(std::isfinite(v) ? v : 0.0f, 0.0f, 1.0f) * 255.0f));
  };
  for (std::size_t i = 0; i < image.rgba.size(); i += 4) {
    const float a = image.rgba[i + 3];
    const float scale = a > 0 ? 1.0f / a : 0.0f;
    for (int c = 0; c < 3; ++c)
      out[i + std::size_t(c)] = to8(image.rgba[i + std::size_t(c)] * scale);
    out[i + 3] = to8(a);
  }
  return out;
}

}  // namespace volstream::render
