// Private: the NIfTI-1 header parser, pure (bytes in, header or Error out) so
// that it can be fuzzed (tests/fuzz/nifti_header_fuzz.cpp).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include <volstream/brickstore/importer.h>

#include "voxel_file.h"

namespace volstream::brickstore::detail {

/// Size of a NIfTI-1 header; a .nii has 4 extension-flag bytes after it.
inline constexpr std::size_t kNiftiHeaderBytes = 348;

/// What volstream takes from a NIfTI-1 header (nifti1.h, NIfTI DFWG 2004).
/// Orientation (qform/sform) is not applied: voxels keep their index order.
struct NiftiHeader {
  Dims dims;                  ///< dim[1..3]; axes past dim[0] are 1
  std::int16_t datatype = 0;  ///< the NIfTI datatype code
  StoredType stored = StoredType::kU8;
  /// What a source yields: defaultVoxelType(stored), or f32 when `scale` is set.
  VoxelType type = VoxelType::kU8;
  Endian endian = Endian::kLittle;  ///< of the file, from sizeof_hdr
  /// |pixdim[1..3]| in millimetres (xyzt_units metres / microns converted; unknown
  /// units taken as mm); a zero, negative-zero or non-finite entry becomes 1.
  std::array<double, 3> spacing{1.0, 1.0, 1.0};
  std::uint64_t voxOffset = 0;  ///< byte offset of the voxels in the data file
  /// Set when scl_slope is finite and non-zero and (slope, inter) is not (1, 0);
  /// a non-finite scl_inter counts as 0. Slope 0 means "no scaling" (NIfTI spec).
  std::optional<LinearScale> scale;
  bool separateImageFile = false;  ///< magic "ni1": voxels in NAME.img beside NAME.hdr
};

/// Parses the first kNiftiHeaderBytes of `bytes` (more are ignored); `path`
/// starts every message. Throws Error: kTruncated if fewer than 348 bytes;
/// kBadHeader for a wrong sizeof_hdr or magic (ANALYZE 7.5, NIfTI-2), bad dim[]
/// or vox_offset; kUnsupportedType for an unsupported datatype or a 4D+ series;
/// kDimensionsTooLarge / kInvalidArgument from validateDims.
NiftiHeader parseNiftiHeader(std::span<const std::byte> bytes, const std::string& path);

/// "uint8", "complex64", ... for a NIfTI datatype code; "unknown" otherwise.
std::string_view niftiDatatypeName(int code);

}  // namespace volstream::brickstore::detail
