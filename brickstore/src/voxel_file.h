// Private: a volume stored as one contiguous block of scalars in a file, plain
// or gzip-compressed. The raw importer (with or without a .nhdr/.mhd sidecar)
// and the NIfTI importer both describe their data as a VoxelFileLayout and get
// a VolumeSource from openVoxelFile(); only the header parsing differs.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/volume_source.h>

namespace volstream::brickstore::detail {

/// Scalar types as a file stores them. Some have no VoxelType of their own and
/// are converted on read (defaultVoxelType): i8 widens to i16 exactly; f64
/// narrows to f32 (rounded to nearest, out-of-range values become +-inf).
enum class StoredType : std::uint8_t { kU8, kI8, kU16, kI16, kF32, kF64 };

/// Bytes per stored scalar: 1, 1, 2, 2, 4, 8.
std::size_t storedBytes(StoredType t);
/// "u8", "i8", "u16", "i16", "f32", "f64".
std::string_view toString(StoredType t);
/// The VoxelType a stored type is read as when no scaling applies.
VoxelType defaultVoxelType(StoredType t);

/// out = float(stored * slope + inter), as NIfTI's scl_slope / scl_inter define.
struct LinearScale {
  double slope = 1.0;
  double inter = 0.0;
};

/// How the voxels lie in the data file.
struct VoxelFileLayout {
  std::string dataPath;  ///< the file holding the voxels
  bool gzip = false;     ///< dataPath is one gzip stream (offset counts decompressed bytes)
  /// Byte offset of the first voxel; nullopt means the voxels end the file (NRRD
  /// "byte skip: -1", MetaImage "HeaderSize = -1"; plain files only).
  std::optional<std::uint64_t> offset = 0;
  StoredType stored = StoredType::kU8;
  Endian endian = Endian::kLittle;
  std::optional<LinearScale> scale;  ///< set: desc.type must be f32
  /// A plain file must be exactly offset + voxels long (raw: any other size means
  /// wrong dims or type, Errc::kSizeMismatch); when false, trailing bytes are
  /// allowed and a short file is Errc::kTruncated (NIfTI).
  bool exactSize = true;
  /// dims, output type, spacing, source and format of the resulting source.
  VolumeDesc desc;
};

/// Opens the layout's data file. Checks dims (validateDims, before any
/// allocation) and, for a plain file, its size. Throws Error naming the file:
/// kIo if it cannot be opened, kSizeMismatch / kTruncated on a wrong size.
/// Reads of a gzip source throw kTruncated or kCorruptCompression naming the slice.
std::unique_ptr<VolumeSource> openVoxelFile(const VoxelFileLayout& layout);

/// True if the file starts with the gzip magic 1f 8b; false if it does not or
/// cannot be read.
bool hasGzipMagic(const std::string& path);

/// Up to `maxBytes` bytes from the start of the file, decompressed if `gzip`
/// (fewer if the file or stream is shorter). Throws Error(kIo) if it cannot be
/// opened, kCorruptCompression if the gzip data is corrupt.
std::vector<std::byte> readFileHead(const std::string& path, std::size_t maxBytes, bool gzip);

}  // namespace volstream::brickstore::detail
