// Raw voxel files, described either by the command line (ImportOptions: dims,
// type, endian, header bytes) or by a sidecar header beside them (NRRD .nhdr,
// MetaImage .mhd; sidecar_header.h). Reading is openVoxelFile's: pread per
// slab for plain files, a gzip stream for NRRD "encoding: gzip".
//
// | input                         | dims/type from   | data file                    |
// |-------------------------------|------------------|------------------------------|
// | NAME.nhdr / NAME.mhd          | the sidecar      | the one it names             |
// | NAME.raw, options give both   | options          | NAME.raw                     |
// | NAME.raw with NAME.nhdr/.mhd  | the sidecar      | NAME.raw (must be the named) |
// | any file, options give both   | options          | the file                     |
// options.spacing overrides the sidecar's spacing; the other raw options are
// ignored when a sidecar describes the file.
#include <array>
#include <cctype>
#include <filesystem>
#include <optional>
#include <span>
#include <string>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>

#include "file_io.h"
#include "sidecar_header.h"
#include "voxel_file.h"

namespace volstream::brickstore {
namespace {

namespace fs = std::filesystem;
using detail::SidecarKind;

constexpr std::array<double, 3> kUnitSpacing{1.0, 1.0, 1.0};

detail::StoredType storedTypeOf(VoxelType t) {
  switch (t) {
    case VoxelType::kU8:
      return detail::StoredType::kU8;
    case VoxelType::kU16:
      return detail::StoredType::kU16;
    case VoxelType::kI16:
      return detail::StoredType::kI16;
    case VoxelType::kF32:
      return detail::StoredType::kF32;
  }
  return detail::StoredType::kU8;
}

bool hasRawExtension(const std::string& input) {
  if (input.size() < 4) return false;
  std::string ext = input.substr(input.size() - 4);
  for (char& c : ext) c = char(std::tolower(static_cast<unsigned char>(c)));
  return ext == ".raw";
}

struct SidecarPath {
  std::string path;
  SidecarKind kind;
};

// NAME.nhdr or NAME.mhd beside NAME.raw, if one exists.
std::optional<SidecarPath> siblingSidecar(const std::string& input) {
  if (!hasRawExtension(input)) return std::nullopt;
  const std::string stem = input.substr(0, input.size() - 4);
  for (auto [ext, kind] :
       {std::pair{".nhdr", SidecarKind::kNrrd}, std::pair{".mhd", SidecarKind::kMetaImage}}) {
    std::error_code ec;
    if (fs::is_regular_file(stem + ext, ec)) return SidecarPath{stem + ext, kind};
  }
  return std::nullopt;
}

std::string readSidecarText(const std::string& path) {
  detail::ReadFile file(path);
  if (file.size() > detail::kMaxSidecarBytes)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: header is {} bytes, more than the {} a sidecar may have", path,
                            file.size(), detail::kMaxSidecarBytes));
  std::string text(file.size(), '\0');
  file.readAt(0, std::as_writable_bytes(std::span(text)));
  return text;
}

std::unique_ptr<VolumeSource> openWithOptions(const std::string& input,
                                              const ImportOptions& options) {
  detail::VoxelFileLayout layout;
  layout.dataPath = input;
  layout.offset = options.headerBytes;
  layout.stored = storedTypeOf(*options.type);
  layout.endian = options.endian;
  layout.exactSize = true;
  layout.desc.dims = *options.dims;
  layout.desc.type = *options.type;
  layout.desc.spacing = options.spacing.value_or(kUnitSpacing);
  layout.desc.source = input;
  layout.desc.format = "raw";
  return detail::openVoxelFile(layout);
}

// `input` is what the user named (the sidecar, or the .raw beside it).
std::unique_ptr<VolumeSource> openSidecar(const std::string& input, const SidecarPath& sidecar,
                                          const ImportOptions& options) {
  const detail::SidecarHeader h =
      detail::parseSidecarHeader(readSidecarText(sidecar.path), sidecar.path, sidecar.kind);
  fs::path data(h.dataFile);
  if (data.is_relative()) data = fs::path(sidecar.path).parent_path() / data;
  std::error_code ec;
  if (!fs::is_regular_file(data, ec))
    throw Error(Errc::kIo, fmt::format("{}: data file '{}' does not exist (looked for {})",
                                       sidecar.path, h.dataFile, data.string()));
  if (input != sidecar.path) {
    const bool same = fs::equivalent(input, data, ec);
    if (ec) throw Error(Errc::kIo, fmt::format("{}: cannot open: {}", input, ec.message()));
    if (!same)
      throw Error(
          Errc::kInvalidArgument,
          fmt::format("{}: the sidecar {} beside it describes '{}', not this file; open the "
                      "sidecar, or give --dims and --type",
                      input, sidecar.path, h.dataFile));
  }
  const bool gzip = h.encoding == detail::SidecarEncoding::kGzip;
  if (gzip && !detail::hasGzipMagic(data.string()))
    throw Error(Errc::kCorruptCompression,
                fmt::format("{}: {} says encoding gzip, but the file does not start with the "
                            "gzip magic 1f 8b",
                            data.string(), sidecar.path));

  detail::VoxelFileLayout layout;
  layout.dataPath = data.string();
  layout.gzip = gzip;
  layout.offset = h.headerBytes;
  layout.stored = h.stored;
  layout.endian = h.endian;
  layout.exactSize = true;
  layout.desc.dims = h.dims;
  layout.desc.type = detail::defaultVoxelType(h.stored);
  layout.desc.spacing = options.spacing.value_or(h.spacing);
  layout.desc.source = input;
  layout.desc.format = "raw";
  return detail::openVoxelFile(layout);
}

class RawImporter final : public Importer {
 public:
  std::string_view id() const override { return "raw"; }

  bool accepts(const std::string& input, const ImportOptions& options) const override {
    if (detail::sidecarKindForPath(input)) return true;
    if (options.dims && options.type) return true;
    return siblingSidecar(input).has_value();
  }

  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options) const override {
    if (auto kind = detail::sidecarKindForPath(input))
      return openSidecar(input, {input, *kind}, options);
    // Explicit options win over a sidecar that happens to lie beside the file.
    if (options.dims && options.type) {
      validateDims(*options.dims, input);
      return openWithOptions(input, options);
    }
    if (auto sidecar = siblingSidecar(input)) return openSidecar(input, *sidecar, options);
    throw Error(Errc::kInvalidArgument,
                fmt::format("{}: a raw file needs --dims X Y Z and --type u8|u16|i16|f32, or a "
                            ".nhdr/.mhd sidecar",
                            input));
  }
};

}  // namespace

std::unique_ptr<Importer> makeRawImporter() {
  return std::make_unique<RawImporter>();
}

}  // namespace volstream::brickstore
