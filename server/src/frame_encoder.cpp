#include "frame_encoder.h"

#include <csetjmp>
#include <stdexcept>
#include <string>

#include <png.h>
#include <turbojpeg.h>

namespace volstream::server {

FrameEncoder::FrameEncoder() : jpeg_(tjInitCompress()) {
  if (!jpeg_) throw std::runtime_error(std::string("libjpeg-turbo: ") + tjGetErrorStr());
}

FrameEncoder::~FrameEncoder() {
  if (jpeg_) tjDestroy(static_cast<tjhandle>(jpeg_));
}

std::vector<std::uint8_t> FrameEncoder::jpeg(std::span<const std::uint8_t> rgba, int width,
                                             int height, int quality) {
  if (rgba.size() != std::size_t(width) * std::size_t(height) * 4)
    throw std::invalid_argument("jpeg: image buffer does not match its size");
  auto handle = static_cast<tjhandle>(jpeg_);
  unsigned char* out = nullptr;
  unsigned long size = 0;
  // TJPF_RGBX reads the alpha byte as padding: no conversion pass.
  if (tjCompress2(handle, rgba.data(), width, 0, height, TJPF_RGBX, &out, &size, TJSAMP_420,
                  quality, TJFLAG_FASTDCT) != 0) {
    const std::string message = tjGetErrorStr2(handle);
    tjFree(out);
    throw std::runtime_error("libjpeg-turbo: " + message);
  }
  std::vector<std::uint8_t> bytes(out, out + size);
  tjFree(out);
  return bytes;
}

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

std::vector<std::uint8_t> FrameEncoder::png(std::span<const std::uint8_t> rgba, int width,
                                            int height) {
  if (rgba.size() != std::size_t(width) * std::size_t(height) * 4)
    throw std::invalid_argument("png: image buffer does not match its size");
  std::vector<std::uint8_t> bytes;
  bytes.reserve(rgba.size() / 2);
  PngWriteState state{&bytes, {}};
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &state, pngError, pngWarning);
  if (!png) throw std::runtime_error("libpng: cannot create a write struct");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    throw std::runtime_error("libpng: cannot create an info struct");
  }
  // libpng reports errors by longjmp: nothing with a destructor may live
  // between setjmp and the calls below (the rows are plain pointers).
  std::vector<png_const_bytep> rows(static_cast<std::size_t>(height));
  for (int y = 0; y < height; ++y) rows[std::size_t(y)] = rgba.data() + std::size_t(y) * width * 4;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    throw std::runtime_error("libpng: " + state.error);
  }
  png_set_write_fn(png, &state, pngWrite, pngFlush);
  png_set_compression_level(png, 1);
  png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);
  png_set_IHDR(png, info, png_uint_32(width), png_uint_32(height), 8, PNG_COLOR_TYPE_RGB,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_BASE, PNG_FILTER_TYPE_BASE);
  png_write_info(png, info);
  png_set_filler(png, 0, PNG_FILLER_AFTER);  // input rows are RGBX: drop the 4th byte
  png_write_rows(png, const_cast<png_bytepp>(rows.data()), png_uint_32(height));
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return bytes;
}

}  // namespace volstream::server
