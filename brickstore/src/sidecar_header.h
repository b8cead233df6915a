// Private: parsers for the text headers that describe a raw voxel file beside
// them: NRRD detached headers (.nhdr, teem.sourceforge.net/nrrd/format.html)
// and MetaImage headers (.mhd, ITK's MetaIO). Pure (text in, header or Error
// out) so that they can be fuzzed (tests/fuzz/sidecar_header_fuzz.cpp).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include <volstream/brickstore/importer.h>

#include "voxel_file.h"

namespace volstream::brickstore::detail {

enum class SidecarKind { kNrrd, kMetaImage };

/// kNrrd for a path ending ".nhdr", kMetaImage for ".mhd" (any case); else nullopt.
std::optional<SidecarKind> sidecarKindForPath(std::string_view path);

enum class SidecarEncoding {
  kRaw,   ///< the data file holds the voxels as they are
  kGzip,  ///< the data file is one gzip stream of them (NRRD "encoding: gzip")
};

/// Larger sidecar files are rejected before they are read (a header is a few lines).
inline constexpr std::size_t kMaxSidecarBytes = std::size_t{1} << 20;

/// What a sidecar says about its data file.
struct SidecarHeader {
  Dims dims;  ///< axes past the third must have size 1
  StoredType stored = StoredType::kU8;
  Endian endian = Endian::kLittle;
  /// NRRD "spacings" or the lengths of "space directions"; MetaImage ElementSpacing
  /// (or ElementSize). A non-positive or non-finite entry becomes 1.
  std::array<double, 3> spacing{1.0, 1.0, 1.0};
  std::string dataFile;  ///< as written: relative to the sidecar's folder unless absolute
  /// Bytes before the voxels (NRRD "byte skip", MetaImage HeaderSize); nullopt
  /// for -1, meaning the voxels end the file. With gzip it counts decompressed bytes.
  std::optional<std::uint64_t> headerBytes = 0;
  SidecarEncoding encoding = SidecarEncoding::kRaw;
};

/// Parses a whole sidecar `text`; `path` starts every message ("PATH:LINE: ..."
/// where a line is to blame). Fields volstream does not need are ignored.
/// Throws Error: kBadHeader for malformed lines, unknown values (with the
/// accepted ones), duplicate or missing required fields; kUnsupportedType for
/// known but unsupported types, encodings, multi-file or multi-channel data;
/// kDimensionsTooLarge from validateDims.
SidecarHeader parseSidecarHeader(std::string_view text, const std::string& path, SidecarKind kind);

}  // namespace volstream::brickstore::detail
