// NIfTI-1 header parsing. Field offsets are those of struct nifti_1_header in
// nifti1.h (NIfTI Data Format Working Group, 2004); every field is read by
// offset with explicit byte order, never by casting the buffer to a struct.
#include "nifti_header.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

#include "file_io.h"

namespace volstream::brickstore::detail {
namespace {

constexpr std::size_t kOffDim = 40;         // short dim[8]
constexpr std::size_t kOffDatatype = 70;    // short datatype
constexpr std::size_t kOffPixdim = 76;      // float pixdim[8]
constexpr std::size_t kOffVoxOffset = 108;  // float vox_offset
constexpr std::size_t kOffSclSlope = 112;   // float scl_slope
constexpr std::size_t kOffSclInter = 116;   // float scl_inter
constexpr std::size_t kOffXyztUnits = 123;  // char xyzt_units
constexpr std::size_t kOffMagic = 344;      // char magic[4]

constexpr std::int32_t kNifti2HeaderBytes = 540;
// vox_offset is a float; beyond this it is garbage, and converting a larger float
// to an integer would be undefined behaviour.
constexpr double kMaxVoxOffset = double(std::uint64_t{1} << 40);

struct Datatype {
  int code;
  std::string_view name;
  std::optional<StoredType> stored;  // nullopt: not supported
};

constexpr Datatype kDatatypes[] = {
    {1, "binary", std::nullopt},        {2, "uint8", StoredType::kU8},
    {4, "int16", StoredType::kI16},     {8, "int32", std::nullopt},
    {16, "float32", StoredType::kF32},  {32, "complex64", std::nullopt},
    {64, "float64", StoredType::kF64},  {128, "rgb24", std::nullopt},
    {256, "int8", StoredType::kI8},     {512, "uint16", StoredType::kU16},
    {768, "uint32", std::nullopt},      {1024, "int64", std::nullopt},
    {1280, "uint64", std::nullopt},     {1536, "float128", std::nullopt},
    {1792, "complex128", std::nullopt}, {2048, "complex256", std::nullopt},
    {2304, "rgba32", std::nullopt},
};

class FieldReader {
 public:
  FieldReader(std::span<const std::byte> bytes, bool swap) : bytes_(bytes), swap_(swap) {}

  template <typename T>
  T get(std::size_t offset) const {
    unsigned char raw[sizeof(T)];
    std::memcpy(raw, bytes_.data() + offset, sizeof(T));
    if (swap_) std::reverse(raw, raw + sizeof(T));
    T v;
    std::memcpy(&v, raw, sizeof(T));
    return v;
  }

 private:
  std::span<const std::byte> bytes_;
  bool swap_;
};

// Header bytes shown in a message: printable ASCII as is, anything else as \xNN,
// so the message stays on one line.
std::string printable(std::span<const std::byte> bytes) {
  std::string out;
  for (std::byte b : bytes) {
    const auto c = static_cast<unsigned char>(b);
    if (c >= 0x20 && c < 0x7f && c != '\\')
      out += char(c);
    else
      out += fmt::format("\\x{:02x}", c);
  }
  return out;
}

std::string supportedList() {
  return "uint8, int16, uint16, float32; int8 read as int16, float64 as float32";
}

}  // namespace

std::string_view niftiDatatypeName(int code) {
  for (const Datatype& d : kDatatypes)
    if (d.code == code) return d.name;
  return "unknown";
}

NiftiHeader parseNiftiHeader(std::span<const std::byte> bytes, const std::string& path) {
  if (bytes.size() < kNiftiHeaderBytes)
    throw Error(Errc::kTruncated,
                fmt::format("{}: truncated NIfTI header: {} bytes, a NIfTI-1 header has {}", path,
                            bytes.size(), kNiftiHeaderBytes));

  // sizeof_hdr is 348 in the writer's byte order, so it tells the byte order.
  const std::int32_t sizeofHdr = FieldReader(bytes, !hostIsLittleEndian()).get<std::int32_t>(0);
  const std::int32_t sizeofHdrBig = FieldReader(bytes, hostIsLittleEndian()).get<std::int32_t>(0);
  NiftiHeader h;
  if (sizeofHdr == std::int32_t(kNiftiHeaderBytes)) {
    h.endian = Endian::kLittle;
  } else if (sizeofHdrBig == std::int32_t(kNiftiHeaderBytes)) {
    h.endian = Endian::kBig;
  } else if (sizeofHdr == kNifti2HeaderBytes || sizeofHdrBig == kNifti2HeaderBytes) {
    throw Error(Errc::kBadHeader,
                fmt::format("{}: NIfTI-2 headers (sizeof_hdr 540) are not supported; "
                            "save the volume as NIfTI-1",
                            path));
  } else {
    throw Error(Errc::kBadHeader,
                fmt::format("{}: not a NIfTI-1 file: sizeof_hdr is {} (0x{:08x} little endian), "
                            "expected 348",
                            path, sizeofHdr, std::uint32_t(sizeofHdr)));
  }
  const FieldReader f(bytes, (h.endian == Endian::kBig) == hostIsLittleEndian());

  const auto magic = bytes.subspan(kOffMagic, 4);
  if (std::memcmp(magic.data(), "n+1\0", 4) == 0) {
    h.separateImageFile = false;
  } else if (std::memcmp(magic.data(), "ni1\0", 4) == 0) {
    h.separateImageFile = true;
  } else {
    throw Error(Errc::kBadHeader,
                fmt::format("{}: bad NIfTI-1 magic '{}' (expected 'n+1' or 'ni1'; ANALYZE 7.5 "
                            "headers are not supported)",
                            path, printable(magic)));
  }

  const auto rank = f.get<std::int16_t>(kOffDim);
  if (rank < 1 || rank > 7)
    throw Error(
        Errc::kBadHeader,
        fmt::format("{}: NIfTI dim[0] is {}; expected 1 to 7 (3 for a volume)", path, rank));
  std::uint64_t extent[3] = {1, 1, 1};
  for (int i = 1; i <= rank; ++i) {
    const auto d = f.get<std::int16_t>(kOffDim + 2 * std::size_t(i));
    if (d < 1)
      throw Error(Errc::kBadHeader,
                  fmt::format("{}: NIfTI dim[{}] is {}; extents must be positive", path, i, d));
    if (i <= 3) {
      extent[i - 1] = std::uint64_t(d);
    } else if (d != 1) {
      throw Error(Errc::kUnsupportedType,
                  fmt::format("{}: NIfTI dim[{}] is {}: data with more than 3 dimensions (time "
                              "series, vectors) is not supported, only a single 3D volume",
                              path, i, d));
    }
  }
  h.dims = {extent[0], extent[1], extent[2]};
  validateDims(h.dims, path);

  h.datatype = f.get<std::int16_t>(kOffDatatype);
  const Datatype* dt = nullptr;
  for (const Datatype& d : kDatatypes)
    if (d.code == h.datatype) dt = &d;
  if (!dt || !dt->stored)
    throw Error(Errc::kUnsupportedType,
                fmt::format("{}: NIfTI datatype {} ({}) is not supported (supported: {})", path,
                            h.datatype, niftiDatatypeName(h.datatype), supportedList()));
  // bitpix is redundant with datatype and not checked: datatype decides.
  h.stored = *dt->stored;

  // xyzt_units bits 0-2: 1 metre, 2 millimetre, 3 micron; spacing is reported in mm.
  const auto units = std::uint8_t(f.get<std::uint8_t>(kOffXyztUnits) & 0x07);
  const double toMm = units == 1 ? 1000.0 : units == 3 ? 0.001 : 1.0;
  for (int i = 0; i < 3; ++i) {
    const double p = std::fabs(double(f.get<float>(kOffPixdim + 4 * std::size_t(i + 1)))) * toMm;
    h.spacing[std::size_t(i)] = std::isfinite(p) && p > 0 ? p : 1.0;
  }

  const double voxOffset = f.get<float>(kOffVoxOffset);
  if (!std::isfinite(voxOffset) || voxOffset < 0 || voxOffset > kMaxVoxOffset ||
      voxOffset != std::floor(voxOffset))
    throw Error(Errc::kBadHeader,
                fmt::format("{}: NIfTI vox_offset {} is not a byte offset", path, voxOffset));
  h.voxOffset = std::uint64_t(voxOffset);
  if (!h.separateImageFile && h.voxOffset < kNiftiHeaderBytes)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: NIfTI vox_offset {} points into the {}-byte header", path,
                            h.voxOffset, kNiftiHeaderBytes));

  const double slope = f.get<float>(kOffSclSlope);
  double inter = f.get<float>(kOffSclInter);
  if (!std::isfinite(inter)) inter = 0;
  if (std::isfinite(slope) && slope != 0 && (slope != 1 || inter != 0))
    h.scale = LinearScale{slope, inter};
  h.type = h.scale ? VoxelType::kF32 : defaultVoxelType(h.stored);
  return h;
}

}  // namespace volstream::brickstore::detail
