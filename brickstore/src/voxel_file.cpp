// Voxel files: a block of scalars read by pread (plain) or streamed through
// zlib's gzFile (gzip), converted slab by slab to the host's byte order and the
// source's voxel type. A gzip stream is never held whole: reads go forward from
// the current position; going backwards re-opens the stream (gzrewind) and
// decompresses up to the requested byte again.
#include "voxel_file.h"

#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>

#include "file_io.h"

namespace volstream::brickstore::detail {
namespace {

// Scratch for conversions: bounded so a huge slice never doubles the slab's memory.
constexpr std::size_t kConvertChunkBytes = std::size_t{4} << 20;
// Skipping forward in a gzip stream decompresses into this much scratch at a time.
constexpr std::size_t kSkipChunkBytes = std::size_t{1} << 20;
// zlib's internal input buffer; larger than the 8 KiB default for fewer read(2)s.
constexpr unsigned kGzipBufferBytes = 256u << 10;
// gzread takes an unsigned length but returns int: stay well inside INT_MAX.
constexpr std::size_t kGzipReadMax = std::size_t{1} << 30;

bool needsSwap(Endian e) {
  return (e == Endian::kBig) == hostIsLittleEndian();
}

// double -> float outside float's range is undefined behaviour in C++, so
// saturate explicitly; NaN passes through.
float toFloat(double v) {
  constexpr double kMax = std::numeric_limits<float>::max();
  if (v > kMax) return std::numeric_limits<float>::infinity();
  if (v < -kMax) return -std::numeric_limits<float>::infinity();
  return float(v);
}

/// Bytes of the (decompressed) data file by offset.
class ByteReader {
 public:
  virtual ~ByteReader() = default;
  virtual void read(std::uint64_t offset, std::span<std::byte> out) = 0;
};

class PlainReader final : public ByteReader {
 public:
  explicit PlainReader(std::unique_ptr<ReadFile> file) : file_(std::move(file)) {}
  void read(std::uint64_t offset, std::span<std::byte> out) override { file_->readAt(offset, out); }

 private:
  std::unique_ptr<ReadFile> file_;
};

class GzipReader final : public ByteReader {
 public:
  /// `dataOffset` and `sliceBytes` only serve to name the slice in errors.
  GzipReader(std::string path, std::uint64_t dataOffset, std::uint64_t sliceBytes)
      : path_(std::move(path)), dataOffset_(dataOffset), sliceBytes_(sliceBytes) {
    open();
  }
  ~GzipReader() override {
    if (file_) ::gzclose(file_);
  }
  GzipReader(const GzipReader&) = delete;
  GzipReader& operator=(const GzipReader&) = delete;

  void read(std::uint64_t offset, std::span<std::byte> out) override {
    if (!positionKnown_ || offset < pos_) {
      // gzrewind refuses a stream that has seen a data error; opening afresh
      // always gives a clean state.
      if (!positionKnown_ || ::gzrewind(file_) != 0) {
        ::gzclose(file_);
        file_ = nullptr;
        open();
      }
      pos_ = 0;
      positionKnown_ = true;
    }
    if (offset > pos_) {
      scratch_.resize(std::min<std::uint64_t>(offset - pos_, kSkipChunkBytes));
      while (pos_ < offset) {
        const std::size_t n = std::min<std::uint64_t>(offset - pos_, scratch_.size());
        readForward({scratch_.data(), n});
      }
    }
    readForward(out);
  }

 private:
  void open() {
    errno = 0;
    file_ = ::gzopen(path_.c_str(), "rbe");
    if (!file_)
      throw Error(Errc::kIo, fmt::format("{}: cannot open: {}", path_,
                                         errno ? errnoMessage() : "out of memory"));
    // Must precede the first read; failure only means the default size is kept.
    ::gzbuffer(file_, kGzipBufferBytes);
  }

  void readForward(std::span<std::byte> out) {
    std::size_t done = 0;
    while (done < out.size()) {
      const auto want = unsigned(std::min(out.size() - done, kGzipReadMax));
      const int n = ::gzread(file_, out.data() + done, want);
      if (n <= 0) {
        pos_ += done;
        positionKnown_ = false;  // the stream's state after an error is not trusted
        throw streamError();
      }
      done += std::size_t(n);
    }
    pos_ += out.size();
  }

  // Names the first slice not delivered whole. zlib decompresses ahead of what
  // was asked for, so the bad bytes lie at or after it, not necessarily in it.
  std::string where() const {
    const std::uint64_t slice = pos_ < dataOffset_ ? 0 : (pos_ - dataOffset_) / sliceBytes_;
    return fmt::format("at slice {} (decompressed byte {})", slice, pos_);
  }

  Error streamError() const {
    int code = Z_OK;
    std::string_view msg = ::gzerror(file_, &code);
    // zlib prefixes its message with the path, which ours already starts with.
    if (msg.starts_with(path_ + ": ")) msg.remove_prefix(path_.size() + 2);
    switch (code) {
      case Z_OK:  // a complete gzip stream that holds fewer bytes than the header promises
        return Error(Errc::kTruncated,
                     fmt::format("{}: gzip data ends {}, before the last voxel", path_, where()));
      case Z_BUF_ERROR:  // zlib's "unexpected end of file": the compressed file is cut short
        return Error(Errc::kTruncated, fmt::format("{}: truncated gzip stream {}", path_, where()));
      case Z_ERRNO:
        return Error(Errc::kIo,
                     fmt::format("{}: read failed {}: {}", path_, where(), errnoMessage()));
      case Z_MEM_ERROR:
        return Error(Errc::kIo, fmt::format("{}: out of memory decompressing {}", path_, where()));
      default:
        return Error(Errc::kCorruptCompression,
                     fmt::format("{}: corrupt gzip stream {}: {}", path_, where(), msg));
    }
  }

  std::string path_;
  gzFile file_ = nullptr;
  std::uint64_t dataOffset_, sliceBytes_;
  std::uint64_t pos_ = 0;  // decompressed bytes consumed so far
  bool positionKnown_ = true;
  std::vector<std::byte> scratch_;
};

template <typename S>
void convertFrom(std::span<const std::byte> in, std::span<std::byte> out, VoxelType outType,
                 const std::optional<LinearScale>& scale) {
  const std::size_t n = in.size() / sizeof(S);
  codec::visitVoxelType(outType, [&]<typename O>() {
    VS_CHECK_EQ(out.size(), n * sizeof(O));
    for (std::size_t i = 0; i < n; ++i) {
      S s;
      std::memcpy(&s, in.data() + i * sizeof(S), sizeof(S));
      O o;
      if constexpr (std::is_same_v<O, float>) {
        o = scale ? toFloat(double(s) * scale->slope + scale->inter) : toFloat(double(s));
      } else {
        // Only widening integer conversions reach here (openVoxelFile checks the pairing).
        o = static_cast<O>(s);
      }
      std::memcpy(out.data() + i * sizeof(O), &o, sizeof(O));
    }
  });
}

void convert(StoredType stored, std::span<const std::byte> in, std::span<std::byte> out,
             VoxelType outType, const std::optional<LinearScale>& scale) {
  switch (stored) {
    case StoredType::kU8:
      return convertFrom<std::uint8_t>(in, out, outType, scale);
    case StoredType::kI8:
      return convertFrom<std::int8_t>(in, out, outType, scale);
    case StoredType::kU16:
      return convertFrom<std::uint16_t>(in, out, outType, scale);
    case StoredType::kI16:
      return convertFrom<std::int16_t>(in, out, outType, scale);
    case StoredType::kF32:
      return convertFrom<float>(in, out, outType, scale);
    case StoredType::kF64:
      return convertFrom<double>(in, out, outType, scale);
  }
}

class VoxelFileSource final : public VolumeSource {
 public:
  VoxelFileSource(const VoxelFileLayout& layout, std::uint64_t offset,
                  std::unique_ptr<ByteReader> reader)
      : desc_(layout.desc),
        stored_(layout.stored),
        scale_(layout.scale),
        offset_(offset),
        swap_(needsSwap(layout.endian)),
        // openVoxelFile pairs types so that equal widths mean equal types.
        direct_(!layout.scale && storedBytes(layout.stored) == codec::bytesPerVoxel(desc_.type)),
        reader_(std::move(reader)) {}

  const VolumeDesc& desc() const override { return desc_; }

  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    VS_CHECK_LE(z0 + count, desc_.dims.z);
    VS_CHECK_EQ(out.size(), count * desc_.sliceBytes());
    const std::size_t inWidth = storedBytes(stored_);
    const std::uint64_t begin = offset_ + z0 * desc_.sliceVoxels() * inWidth;
    if (direct_) {
      reader_->read(begin, out);
      if (swap_) byteSwapInPlace(out, inWidth);
      return;
    }
    const std::size_t outWidth = codec::bytesPerVoxel(desc_.type);
    const std::uint64_t voxels = count * desc_.sliceVoxels();
    const std::uint64_t chunk = std::max<std::uint64_t>(kConvertChunkBytes / inWidth, 1);
    scratch_.resize(std::min(voxels, chunk) * inWidth);
    for (std::uint64_t v = 0; v < voxels; v += chunk) {
      const std::uint64_t n = std::min(chunk, voxels - v);
      std::span<std::byte> in(scratch_.data(), n * inWidth);
      reader_->read(begin + v * inWidth, in);
      if (swap_) byteSwapInPlace(in, inWidth);
      convert(stored_, in, out.subspan(v * outWidth, n * outWidth), desc_.type, scale_);
    }
  }

 private:
  VolumeDesc desc_;
  StoredType stored_;
  std::optional<LinearScale> scale_;
  std::uint64_t offset_;
  bool swap_;
  bool direct_;  // stored bytes are the output bytes (up to byte order)
  std::unique_ptr<ByteReader> reader_;
  std::vector<std::byte> scratch_;
};

std::string sizeProblem(const VoxelFileLayout& layout, std::uint64_t fileBytes,
                        std::uint64_t dataBytes, std::uint64_t headerBytes) {
  std::string msg =
      fmt::format("{}: file has {} bytes but {} {} needs {} bytes", layout.dataPath, fileBytes,
                  layout.desc.dims.toString(), toString(layout.stored), dataBytes);
  if (headerBytes > 0) msg += fmt::format(" (+ {} header bytes)", headerBytes);
  return msg;
}

}  // namespace

std::size_t storedBytes(StoredType t) {
  switch (t) {
    case StoredType::kU8:
    case StoredType::kI8:
      return 1;
    case StoredType::kU16:
    case StoredType::kI16:
      return 2;
    case StoredType::kF32:
      return 4;
    case StoredType::kF64:
      return 8;
  }
  return 1;
}

std::string_view toString(StoredType t) {
  switch (t) {
    case StoredType::kU8:
      return "u8";
    case StoredType::kI8:
      return "i8";
    case StoredType::kU16:
      return "u16";
    case StoredType::kI16:
      return "i16";
    case StoredType::kF32:
      return "f32";
    case StoredType::kF64:
      return "f64";
  }
  return "?";
}

VoxelType defaultVoxelType(StoredType t) {
  switch (t) {
    case StoredType::kU8:
      return VoxelType::kU8;
    case StoredType::kI8:
      return VoxelType::kI16;
    case StoredType::kU16:
      return VoxelType::kU16;
    case StoredType::kI16:
      return VoxelType::kI16;
    case StoredType::kF32:
    case StoredType::kF64:
      return VoxelType::kF32;
  }
  return VoxelType::kU8;
}

std::unique_ptr<VolumeSource> openVoxelFile(const VoxelFileLayout& layout) {
  const VolumeDesc& desc = layout.desc;
  validateDims(desc.dims, desc.source);
  // Callers pick the output type; only these pairings are converted.
  VS_CHECK(desc.type == (layout.scale ? VoxelType::kF32 : defaultVoxelType(layout.stored)));
  const std::uint64_t sliceBytes = desc.sliceVoxels() * storedBytes(layout.stored);
  const std::uint64_t dataBytes = sliceBytes * desc.dims.z;

  if (layout.gzip) {
    VS_CHECK(layout.offset.has_value());  // "data ends the file" needs a known file size
    return std::make_unique<VoxelFileSource>(
        layout, *layout.offset,
        std::make_unique<GzipReader>(layout.dataPath, *layout.offset, sliceBytes));
  }

  auto file = std::make_unique<ReadFile>(layout.dataPath);
  const std::uint64_t fileBytes = file->size();
  std::uint64_t offset = 0;
  if (!layout.offset) {
    if (fileBytes < dataBytes)
      throw Error(Errc::kSizeMismatch, sizeProblem(layout, fileBytes, dataBytes, 0));
    offset = fileBytes - dataBytes;
  } else {
    offset = *layout.offset;
    // dataBytes <= 2^46 * 8 and offsets come from 64-bit fields: guard the sum anyway.
    const bool overflow = offset > std::numeric_limits<std::uint64_t>::max() - dataBytes;
    const std::uint64_t need =
        overflow ? std::numeric_limits<std::uint64_t>::max() : offset + dataBytes;
    if (layout.exactSize && fileBytes != need)
      throw Error(Errc::kSizeMismatch, sizeProblem(layout, fileBytes, dataBytes, offset));
    if (!layout.exactSize && fileBytes < need)
      throw Error(Errc::kTruncated, sizeProblem(layout, fileBytes, dataBytes, offset));
  }
  return std::make_unique<VoxelFileSource>(layout, offset,
                                           std::make_unique<PlainReader>(std::move(file)));
}

bool hasGzipMagic(const std::string& path) {
  try {
    ReadFile file(path);
    if (file.size() < 2) return false;
    std::byte magic[2];
    file.readAt(0, magic);
    return magic[0] == std::byte{0x1f} && magic[1] == std::byte{0x8b};
  } catch (const Error&) {
    return false;
  }
}

std::vector<std::byte> readFileHead(const std::string& path, std::size_t maxBytes, bool gzip) {
  if (!gzip) {
    ReadFile file(path);
    std::vector<std::byte> out(std::min<std::uint64_t>(file.size(), maxBytes));
    file.readAt(0, out);
    return out;
  }
  errno = 0;
  gzFile gz = ::gzopen(path.c_str(), "rbe");
  if (!gz)
    throw Error(Errc::kIo,
                fmt::format("{}: cannot open: {}", path, errno ? errnoMessage() : "out of memory"));
  std::vector<std::byte> out(std::min(maxBytes, kGzipReadMax));
  const int n = ::gzread(gz, out.data(), unsigned(out.size()));
  int code = Z_OK;
  std::string msg = ::gzerror(gz, &code);
  if (msg.starts_with(path + ": ")) msg.erase(0, path.size() + 2);
  ::gzclose(gz);
  // A cut-short stream (Z_BUF_ERROR) still yields what it has; the header parser
  // then reports the header as truncated.
  if (n < 0 || (code != Z_OK && code != Z_BUF_ERROR)) {
    if (code == Z_ERRNO)
      throw Error(Errc::kIo, fmt::format("{}: read failed: {}", path, errnoMessage()));
    throw Error(Errc::kCorruptCompression,
                fmt::format("{}: corrupt gzip stream in the header: {}", path, msg));
  }
  out.resize(std::size_t(n));
  return out;
}

}  // namespace volstream::brickstore::detail
