// NIfTI-1 volumes: single-file .nii / .nii.gz (magic "n+1") and .hdr/.img
// pairs (magic "ni1", the .img plain or gzipped). The header is parsed by
// parseNiftiHeader; the voxels are read by openVoxelFile at vox_offset, plain
// by pread or, when the file starts with the gzip magic 1f 8b (whatever its
// name), streamed through zlib and never held whole.
//
// Types: uint8, int16, uint16, float32 as themselves; int8 widened to i16;
// float64 narrowed to f32; scl_slope/scl_inter scaling (nifti_header.h) makes
// any of them f32. options.spacing overrides pixdim; other options are ignored.
#include <array>
#include <cctype>
#include <cstring>
#include <filesystem>
#include <string>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>

#include "nifti_header.h"
#include "voxel_file.h"

namespace volstream::brickstore {
namespace {

bool endsWithIgnoringCase(const std::string& s, std::string_view suffix) {
  if (s.size() < suffix.size()) return false;
  for (std::size_t i = 0; i < suffix.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(s[s.size() - suffix.size() + i])) != suffix[i])
      return false;
  return true;
}

// Whether `path` holds a NIfTI-1 header (sizeof_hdr 348 in either byte order
// and a NIfTI magic), plain or gzipped. Never throws: accepts() must not.
bool looksLikeNifti(const std::string& path) {
  try {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) return false;
    const auto head =
        detail::readFileHead(path, detail::kNiftiHeaderBytes, detail::hasGzipMagic(path));
    if (head.size() < detail::kNiftiHeaderBytes) return false;
    const auto* b = reinterpret_cast<const unsigned char*>(head.data());
    const bool little = b[0] == 0x5c && b[1] == 0x01 && b[2] == 0 && b[3] == 0;
    const bool big = b[0] == 0 && b[1] == 0 && b[2] == 0x01 && b[3] == 0x5c;
    return (little || big) &&
           (std::memcmp(b + 344, "n+1\0", 4) == 0 || std::memcmp(b + 344, "ni1\0", 4) == 0);
  } catch (const Error&) {
    return false;
  }
}

// The .img (or .img.gz) that holds the voxels of a "ni1" header.
std::string imageFileFor(const std::string& headerPath) {
  if (!endsWithIgnoringCase(headerPath, ".hdr"))
    throw Error(Errc::kBadHeader,
                fmt::format("{}: NIfTI magic 'ni1' puts the voxels in a separate .img file, but "
                            "this file is not named .hdr",
                            headerPath));
  const std::string stem = headerPath.substr(0, headerPath.size() - 4);
  for (const char* ext : {".img", ".img.gz"}) {
    std::error_code ec;
    if (std::filesystem::is_regular_file(stem + ext, ec)) return stem + ext;
  }
  throw Error(Errc::kIo,
              fmt::format("{}: image file {}.img does not exist (the header's magic 'ni1' puts "
                          "the voxels there)",
                          headerPath, stem));
}

class NiftiImporter final : public Importer {
 public:
  std::string_view id() const override { return "nifti"; }

  bool accepts(const std::string& input, const ImportOptions&) const override {
    if (endsWithIgnoringCase(input, ".nii") || endsWithIgnoringCase(input, ".nii.gz")) return true;
    // A .hdr, or a file of any other name, is claimed by its contents.
    return looksLikeNifti(input);
  }

  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options) const override {
    const bool gzip = detail::hasGzipMagic(input);
    const auto head = detail::readFileHead(input, detail::kNiftiHeaderBytes, gzip);
    const detail::NiftiHeader h = detail::parseNiftiHeader(head, input);

    detail::VoxelFileLayout layout;
    layout.dataPath = h.separateImageFile ? imageFileFor(input) : input;
    layout.gzip = h.separateImageFile ? detail::hasGzipMagic(layout.dataPath) : gzip;
    layout.offset = h.voxOffset;
    layout.stored = h.stored;
    layout.endian = h.endian;
    layout.scale = h.scale;
    layout.exactSize = false;  // trailing bytes after the voxels are harmless
    layout.desc.dims = h.dims;
    layout.desc.type = h.type;
    layout.desc.spacing = options.spacing.value_or(h.spacing);
    layout.desc.source = input;
    layout.desc.format = "nifti";
    return detail::openVoxelFile(layout);
  }
};

}  // namespace

std::unique_ptr<Importer> makeNiftiImporter() {
  return std::make_unique<NiftiImporter>();
}

}  // namespace volstream::brickstore
