// OpenVDB importer: the first float grid of a .vdb file, copied voxel for voxel
// into a dense f32 volume over the grid's active voxel bounding box.
//
// | input / option         | meaning                                                      |
// |------------------------|--------------------------------------------------------------|
// | PATH.vdb (any case)    | an OpenVDB file, format version 222 or later, with offsets   |
// | ImportOptions::spacing | overrides the grid transform's voxelSize()                   |
//
// Which grid: the first grid of type openvdb::FloatGrid in file order (other grids,
// and later float grids, are ignored). The volume is that grid's active voxel
// bounding box: dims = its extents, voxel (0,0,0) = its min corner. Active voxels
// and active tiles keep their values; every inactive voxel inside the box reads as
// the grid's background, which is also reported in VolumeDesc::background.
//
// Memory: the chosen grid is loaded whole (it is sparse, so this is what the file
// holds for it, not the dense box); readSlab() then densifies only the slab asked for.
//
// Hostile files: OpenVDB's reader trusts sizes it reads, and on a truncated file
// reads uninitialised values (huge allocations, garbage strings). So before OpenVDB
// sees the file, readGridDirectory() walks the header and grid descriptors with
// bounds-checked reads and rejects a file that is not a VDB or ends before a grid
// does. Garbage inside an intact grid is beyond what this check can see; OpenVDB's
// exceptions from it are still caught and rethrown as Error.
#include <algorithm>
#include <cctype>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <vector>

#include <fmt/format.h>
#include <openvdb/io/File.h>
#include <openvdb/openvdb.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>
#include <volstream/codec/check.h>

#include "file_io.h"
#include "vdb_header.h"

namespace volstream::brickstore {
namespace {

using FloatLeaf = openvdb::FloatTree::LeafNodeType;

// Layout constants of the VDB file format (OpenVDB io/Archive.cc, GridDescriptor.cc).
constexpr std::int64_t kVdbMagic = 0x56444220;
constexpr std::uint32_t kOldestFileVersion = 222;  // OPENVDB_FILE_VERSION_NODE_MASK_COMPRESSION
constexpr std::size_t kUuidChars = 36;             // boost::uuids text form
constexpr std::string_view kHalfFloatSuffix = "_HalfFloat";
constexpr char kUniqueNameSeparator = '\x1e';
// Names and type names are short; a longer length means the bytes are not a VDB.
constexpr std::uint32_t kMaxStringBytes = 1u << 16;
// OpenVDB exception texts can carry bytes read from the file; keep messages one short line.
constexpr std::size_t kMaxQuotedChars = 200;

void initializeOpenVdbOnce() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

/// Printable, bounded copy of text that may hold file bytes.
std::string printable(std::string_view s) {
  std::string out;
  for (char c : s.substr(0, kMaxQuotedChars))
    out += std::isprint(static_cast<unsigned char>(c)) ? c : '?';
  if (s.size() > kMaxQuotedChars) out += "...";
  return out;
}

/// One grid descriptor of the file, in file order.
struct GridEntry {
  std::string uniqueName;  // as stored: "name", or "name\x1eN" when names repeat
  std::string type;        // e.g. "Tree_float_5_4_3", without the _HalfFloat suffix

  /// The name File::readGrid() resolves to exactly this descriptor: "name[N]" for
  /// repeated names (a plain repeated name would be ambiguous and make OpenVDB warn).
  std::string lookupName() const {
    const std::size_t sep = uniqueName.find(kUniqueNameSeparator);
    if (sep == std::string::npos) return uniqueName;
    return uniqueName.substr(0, sep) + "[" + uniqueName.substr(sep + 1) + "]";
  }
  /// "int32" from "Tree_int32_5_4_3"; the whole type if it has another shape.
  std::string valueType() const {
    std::string_view t = type;
    if (!t.starts_with("Tree_")) return type;
    t.remove_prefix(5);
    // Drop the node-size suffix "_5_4_3".
    while (true) {
      const std::size_t us = t.rfind('_');
      if (us == std::string_view::npos || us + 1 == t.size()) break;
      const std::string_view tail = t.substr(us + 1);
      if (!std::all_of(tail.begin(), tail.end(), [](char c) { return c >= '0' && c <= '9'; }))
        break;
      t = t.substr(0, us);
    }
    return std::string(t);
  }
};

/// Bounds-checked sequential reads of a file in host byte order (OpenVDB writes
/// its native order, little-endian on every platform it supports).
class Cursor {
 public:
  explicit Cursor(const detail::ReadFile& file) : file_(file) {}

  std::uint64_t pos() const { return pos_; }
  void seek(std::uint64_t pos) { pos_ = pos; }

  template <typename T>
  T read() {
    T v{};
    file_.readAt(pos_, std::as_writable_bytes(std::span(&v, 1)));
    pos_ += sizeof(T);
    return v;
  }

  void skip(std::uint64_t n, std::string_view what) {
    if (n > file_.size() || pos_ > file_.size() - n)
      throw Error(Errc::kTruncated, fmt::format("{}: file ends inside {} at byte {} ({} bytes)",
                                                file_.path(), what, pos_, file_.size()));
    pos_ += n;
  }

  /// A uint32 length followed by that many bytes (OpenVDB util/Name.h readString).
  std::string readString(std::string_view what) {
    const auto n = read<std::uint32_t>();
    if (n > kMaxStringBytes)
      throw Error(Errc::kBadHeader, fmt::format("{}: {} at byte {} claims {} bytes; not a VDB file",
                                                file_.path(), what, pos_ - 4, n));
    std::string s(n, '\0');
    file_.readAt(pos_, std::as_writable_bytes(std::span(s.data(), s.size())));
    pos_ += n;
    return s;
  }

 private:
  const detail::ReadFile& file_;
  std::uint64_t pos_ = 0;
};

/// Walks header, file metadata and grid descriptors (Archive::readHeader,
/// MetaMap::readMeta, File::readGridDescriptors) and checks that every grid lies
/// inside the file. Throws kBadHeader for a file that is not a (supported) VDB,
/// kTruncated for one that ends early.
std::vector<GridEntry> readGridDirectory(const detail::ReadFile& file) {
  const std::string& path = file.path();
  Cursor in(file);
  if (file.size() < sizeof(std::int64_t) || in.read<std::int64_t>() != kVdbMagic)
    throw Error(Errc::kBadHeader, fmt::format("{}: not an OpenVDB file (bad magic)", path));
  const auto version = in.read<std::uint32_t>();
  if (version > openvdb::OPENVDB_FILE_VERSION)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: OpenVDB file format version {} is newer than this reader's {}",
                            path, version, openvdb::OPENVDB_FILE_VERSION));
  if (version < kOldestFileVersion)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: OpenVDB file format version {} is older than {}, not supported",
                            path, version, kOldestFileVersion));
  in.read<std::uint32_t>();  // library major version
  in.read<std::uint32_t>();  // library minor version
  if (in.read<char>() == 0)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: written as a stream without grid offsets; not supported", path));
  // The UUID is text, read with operator>>, which skips leading whitespace.
  for (char c = in.read<char>(); std::isspace(static_cast<unsigned char>(c)); c = in.read<char>()) {
  }
  in.skip(kUuidChars - 1, "the file UUID");

  const auto metaCount = in.read<std::uint32_t>();
  for (std::uint32_t i = 0; i < metaCount; ++i) {
    in.readString("a file metadata name");
    in.readString("a file metadata type");
    in.skip(in.read<std::uint32_t>(), "a file metadata value");
  }

  const auto gridCount = in.read<std::int32_t>();
  if (gridCount < 0)
    throw Error(Errc::kBadHeader, fmt::format("{}: negative grid count {}", path, gridCount));
  std::vector<GridEntry> grids;
  for (std::int32_t i = 0; i < gridCount; ++i) {
    GridEntry g;
    g.uniqueName = in.readString("a grid name");
    g.type = in.readString("a grid type");
    if (g.type.ends_with(kHalfFloatSuffix)) g.type.resize(g.type.size() - kHalfFloatSuffix.size());
    in.readString("a grid's instance parent");
    const auto gridPos = in.read<std::int64_t>();
    in.read<std::int64_t>();  // block position; 0 for an instance, inside [grid, end] otherwise
    const auto endPos = in.read<std::int64_t>();
    const std::string shown = printable(g.lookupName());
    if (endPos > std::int64_t(file.size()))
      throw Error(Errc::kTruncated,
                  fmt::format("{}: grid '{}' ends at byte {} but the file has {} bytes", path,
                              shown, endPos, file.size()));
    if (gridPos < std::int64_t(in.pos()) || endPos < gridPos)
      throw Error(Errc::kBadHeader, fmt::format("{}: grid '{}' has inconsistent offsets {}..{}",
                                                path, shown, gridPos, endPos));
    in.seek(std::uint64_t(endPos));
    grids.push_back(std::move(g));
  }
  return grids;
}

class VdbSource final : public VolumeSource {
 public:
  VdbSource(openvdb::FloatGrid::ConstPtr grid, const openvdb::CoordBBox& box, VolumeDesc desc)
      : grid_(std::move(grid)),
        accessor_(grid_->getConstAccessor()),
        box_(box),
        desc_(std::move(desc)),
        background_(grid_->background()) {}

  const VolumeDesc& desc() const override { return desc_; }

  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    VS_CHECK_LE(z0 + count, desc_.dims.z);
    VS_CHECK_EQ(out.size(), count * desc_.sliceBytes());
    if (reinterpret_cast<std::uintptr_t>(out.data()) % alignof(float) == 0) {
      fillSlab(z0, count, reinterpret_cast<float*>(out.data()));
    } else {
      scratch_.resize(out.size() / sizeof(float));
      fillSlab(z0, count, scratch_.data());
      std::memcpy(out.data(), scratch_.data(), out.size());
    }
  }

 private:
  static constexpr std::int64_t kLeafDim = FloatLeaf::DIM;

  static std::int64_t leafFloor(std::int64_t c) { return c & ~(kLeafDim - 1); }

  // Walks the slab in leaf-aligned 8^3 blocks: a block is either one leaf node
  // (per-voxel active mask) or lies wholly inside one tile or the background, so
  // each costs one accessor probe plus the copy, and nothing outside the slab is
  // touched (the accessor caches the path, so neighbouring probes are cheap).
  void fillSlab(std::uint64_t z0, std::uint64_t count, float* dst) {
    const std::int64_t nx = std::int64_t(desc_.dims.x), ny = std::int64_t(desc_.dims.y);
    const std::int64_t xBegin = box_.min().x(), xEnd = xBegin + nx;
    const std::int64_t yBegin = box_.min().y(), yEnd = yBegin + ny;
    const std::int64_t zBegin = box_.min().z() + std::int64_t(z0);
    const std::int64_t zEnd = zBegin + std::int64_t(count);
    std::fill(dst, dst + count * desc_.sliceVoxels(), background_);
    auto at = [&](std::int64_t x, std::int64_t y, std::int64_t z) -> float& {
      return dst[std::size_t(((z - zBegin) * ny + (y - yBegin)) * nx + (x - xBegin))];
    };
    for (std::int64_t bz = leafFloor(zBegin); bz < zEnd; bz += kLeafDim) {
      const std::int64_t z1 = std::max(bz, zBegin), z2 = std::min(bz + kLeafDim, zEnd);
      for (std::int64_t by = leafFloor(yBegin); by < yEnd; by += kLeafDim) {
        const std::int64_t y1 = std::max(by, yBegin), y2 = std::min(by + kLeafDim, yEnd);
        for (std::int64_t bx = leafFloor(xBegin); bx < xEnd; bx += kLeafDim) {
          const std::int64_t x1 = std::max(bx, xBegin), x2 = std::min(bx + kLeafDim, xEnd);
          const openvdb::Coord origin{openvdb::Int32(bx), openvdb::Int32(by), openvdb::Int32(bz)};
          if (const FloatLeaf* leaf = accessor_.probeConstLeaf(origin)) {
            for (std::int64_t z = z1; z < z2; ++z)
              for (std::int64_t y = y1; y < y2; ++y)
                for (std::int64_t x = x1; x < x2; ++x) {
                  const openvdb::Index i = FloatLeaf::coordToOffset(
                      openvdb::Coord(openvdb::Int32(x), openvdb::Int32(y), openvdb::Int32(z)));
                  if (leaf->isValueOn(i)) at(x, y, z) = leaf->getValue(i);
                }
            continue;
          }
          float tile = background_;
          if (!accessor_.probeValue(origin, tile)) continue;  // inactive: background
          for (std::int64_t z = z1; z < z2; ++z)
            for (std::int64_t y = y1; y < y2; ++y) std::fill_n(&at(x1, y, z), x2 - x1, tile);
        }
      }
    }
  }

  openvdb::FloatGrid::ConstPtr grid_;
  openvdb::FloatGrid::ConstAccessor accessor_;  // after grid_: it refers to grid_'s tree
  openvdb::CoordBBox box_;
  VolumeDesc desc_;
  float background_;
  std::vector<float> scratch_;
};

class VdbImporter final : public Importer {
 public:
  std::string_view id() const override { return "vdb"; }

  bool accepts(const std::string& input, const ImportOptions&) const override {
    std::string ext = std::filesystem::path(input).extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char c) { return char(std::tolower(c)); });
    return ext == ".vdb";
  }

  std::unique_ptr<VolumeSource> open(const std::string& path,
                                     const ImportOptions& options) const override {
    initializeOpenVdbOnce();
    std::vector<GridEntry> grids;
    {
      const detail::ReadFile file(path);  // kIo for a missing or unreadable file
      grids = readGridDirectory(file);
    }
    const auto chosen = std::find_if(grids.begin(), grids.end(), [](const GridEntry& g) {
      return g.type == openvdb::FloatGrid::gridType();
    });
    if (chosen == grids.end()) {
      std::vector<std::string> listed;
      for (const GridEntry& g : grids)
        listed.push_back(
            fmt::format("{} ({})", printable(g.lookupName()), printable(g.valueType())));
      throw Error(Errc::kNoFloatGrid,
                  fmt::format("{}: no float grid (grids: {})", path,
                              listed.empty() ? std::string("none")
                                             : fmt::format("{}", fmt::join(listed, ", "))));
    }
    const std::string name = chosen->lookupName();

    openvdb::FloatGrid::Ptr grid;
    try {
      openvdb::io::File file(path);
      file.open(/*delayLoad=*/false);  // no mmap: the file may change after open
      grid = openvdb::gridPtrCast<openvdb::FloatGrid>(file.readGrid(name));
      file.close();
    } catch (const openvdb::Exception& e) {
      throw Error(Errc::kBadHeader, fmt::format("{}: OpenVDB cannot read grid '{}': {}", path,
                                                printable(name), printable(e.what())));
    } catch (const std::bad_alloc&) {
      throw Error(Errc::kBadHeader,
                  fmt::format("{}: grid '{}' does not fit in memory (corrupt file?)", path,
                              printable(name)));
    } catch (const std::exception& e) {
      throw Error(Errc::kBadHeader, fmt::format("{}: cannot read grid '{}': {}", path,
                                                printable(name), printable(e.what())));
    }
    if (!grid)
      throw Error(Errc::kBadHeader, fmt::format("{}: grid '{}' did not read back as a float grid",
                                                path, printable(name)));

    const openvdb::CoordBBox box = grid->evalActiveVoxelBoundingBox();
    if (box.empty())
      throw Error(Errc::kInvalidArgument,
                  fmt::format("{}: float grid '{}' has no active voxels", path, printable(name)));
    VolumeDesc desc;
    // Extents in 64 bits: a box spanning the whole Int32 range overflows Coord::dim().
    auto extent = [&](int axis) {
      return std::uint64_t(std::int64_t(box.max()[axis]) - std::int64_t(box.min()[axis]) + 1);
    };
    desc.dims = {extent(0), extent(1), extent(2)};
    validateDims(desc.dims, path);
    desc.type = VoxelType::kF32;
    const openvdb::Vec3d voxelSize = grid->voxelSize();
    desc.spacing = options.spacing.value_or(std::array{voxelSize[0], voxelSize[1], voxelSize[2]});
    desc.source = path;
    desc.format = "vdb";
    desc.background = double(grid->background());
    return std::make_unique<VdbSource>(grid, box, std::move(desc));
  }
};

}  // namespace

namespace detail {

std::vector<VdbGridDescriptor> readVdbGridDirectory(const std::string& path) {
  const ReadFile file(path);
  std::vector<VdbGridDescriptor> out;
  for (const GridEntry& g : readGridDirectory(file)) out.push_back({g.lookupName(), g.type});
  return out;
}

}  // namespace detail

std::unique_ptr<Importer> makeVdbImporter() {
  return std::make_unique<VdbImporter>();
}

}  // namespace volstream::brickstore
