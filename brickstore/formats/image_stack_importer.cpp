// Image-stack importer: a volume whose z slices are 2D images (TIFF, PNG), read
// through OpenImageIO one slice at a time.
//
// | input                        | slices                                                  |
// |------------------------------|---------------------------------------------------------|
// | DIR (a directory)            | its .tif/.tiff/.png files (any case, not dot-files), in  |
// |                              | natural order: slice2 < slice10                          |
// | PATTERN, e.g. "d/s_%04d.png" | exactly one %d, %Nd or %0Nd ("%%" is a literal %):       |
// |                              | index 0 (or 1 when 0 is absent) up to the first gap      |
// | FILE.tif/.tiff/.png          | the file's subimages (pages of a multi-page TIFF)        |
// | ImportOptions::spacing       | overrides the default spacing of 1,1,1                   |
//
// Voxel type from channel 0's pixel type: uint8 -> u8, uint16 -> u16, int16 -> i16,
// half/float -> f32; anything else is Errc::kUnsupportedType. Only channel 0 is
// read: an RGB(A) stack yields its red channel (alpha is not premultiplied in, as
// OIIO would by default). In a directory or pattern stack each file's first
// subimage is its slice.
//
// Every slice must match slice 0 in width, height, channel count and pixel type
// (Errc::kInconsistentSlices). Gaps are errors, not ends, when more slices follow:
// a pattern with a gap followed by a file within kGapLookahead indices, or a
// directory whose files all read PREFIX<number>SUFFIX with a number skipped, is
// Errc::kMissingSlice. Headers of all slices are checked at open(), so a bad stack
// fails before a long build starts; readSlab() opens only the slices it returns.
#include <algorithm>
#include <cctype>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <string_view>
#include <vector>

#include <OpenImageIO/imageio.h>
#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/importer.h>
#include <volstream/codec/check.h>

namespace volstream::brickstore {
namespace {

namespace fs = std::filesystem;

/// How many indices past the first missing one a pattern stack is searched for
/// more files, to tell "the stack ends here" from "a slice is missing".
constexpr std::uint64_t kGapLookahead = 16;
/// Widest %Nd a pattern may ask for; more is a typo, not a file name.
constexpr int kMaxPatternWidth = 32;
/// Longest digit run read as a slice number in a directory (fits in 64 bits).
constexpr std::size_t kMaxNumberDigits = 18;

bool isDigit(char c) {
  return c >= '0' && c <= '9';
}

std::string lowercase(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

/// OIIO error text can span several lines (one per library layer); messages here
/// are one line.
std::string oneLine(std::string_view text) {
  std::string out;
  for (char c : text) {
    if (c == '\n') {
      if (!out.empty() && !out.ends_with("; ")) out += "; ";
    } else {
      out += c;
    }
  }
  while (out.ends_with("; ")) out.resize(out.size() - 2);
  return out;
}

bool hasImageExtension(const fs::path& p) {
  const std::string ext = lowercase(p.extension().string());
  return ext == ".tif" || ext == ".tiff" || ext == ".png";
}

/// Three-way comparison where digit runs compare as numbers ("s2" < "s10");
/// equal numbers with different zero padding fall back to plain order.
int compareNatural(std::string_view a, std::string_view b) {
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (isDigit(a[i]) && isDigit(b[j])) {
      std::size_t ie = i, je = j;
      while (ie < a.size() && isDigit(a[ie])) ++ie;
      while (je < b.size() && isDigit(b[je])) ++je;
      auto significant = [](std::string_view d) {
        const std::size_t k = d.find_first_not_of('0');
        return k == std::string_view::npos ? std::string_view() : d.substr(k);
      };
      const std::string_view na = significant(a.substr(i, ie - i));
      const std::string_view nb = significant(b.substr(j, je - j));
      if (na.size() != nb.size()) return na.size() < nb.size() ? -1 : 1;
      if (const int c = na.compare(nb)) return c < 0 ? -1 : 1;
      i = ie;
      j = je;
      continue;
    }
    if (a[i] != b[j])
      return static_cast<unsigned char>(a[i]) < static_cast<unsigned char>(b[j]) ? -1 : 1;
    ++i;
    ++j;
  }
  if (i < a.size()) return 1;
  if (j < b.size()) return -1;
  return a.compare(b) < 0 ? -1 : a.compare(b) > 0 ? 1 : 0;
}

/// A printf-style file name pattern with one integer conversion.
struct Pattern {
  std::string prefix, suffix;
  int width = 0;
  bool zeroPad = false;

  std::string name(std::uint64_t index) const {
    return zeroPad ? fmt::format("{}{:0{}}{}", prefix, index, width, suffix)
                   : fmt::format("{}{:>{}}{}", prefix, index, width, suffix);
  }
};

/// Parses PREFIX%[0][N]dSUFFIX ("%%" stands for "%" outside the conversion);
/// nullopt for anything else, including other conversions, so no user text is
/// ever handed to printf.
std::optional<Pattern> parsePattern(std::string_view s) {
  Pattern p;
  bool found = false;
  std::string* text = &p.prefix;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      *text += s[i];
      continue;
    }
    if (i + 1 < s.size() && s[i + 1] == '%') {
      *text += '%';
      ++i;
      continue;
    }
    if (found) return std::nullopt;
    std::size_t k = i + 1;
    if (k < s.size() && s[k] == '0') {
      p.zeroPad = true;
      ++k;
    }
    while (k < s.size() && isDigit(s[k])) {
      p.width = p.width * 10 + (s[k] - '0');
      if (p.width > kMaxPatternWidth) return std::nullopt;
      ++k;
    }
    if (k >= s.size() || s[k] != 'd') return std::nullopt;
    found = true;
    text = &p.suffix;
    i = k;
  }
  if (!found) return std::nullopt;
  return p;
}

bool isFile(const std::string& path) {
  std::error_code ec;
  return fs::is_regular_file(path, ec);
}

/// One z slice: a file and which of its subimages.
struct Slice {
  std::string path;
  int subimage = 0;
};

std::vector<Slice> patternSlices(const std::string& input, const Pattern& pattern) {
  std::uint64_t first = 0;
  if (!isFile(pattern.name(0))) {
    if (!isFile(pattern.name(1)))
      throw Error(Errc::kMissingSlice, fmt::format("{}: no slice found (neither {} nor {} exists)",
                                                   input, pattern.name(0), pattern.name(1)));
    first = 1;
  }
  std::vector<Slice> slices;
  std::uint64_t end = first;
  // One past the axis limit is enough for validateDims to reject the stack.
  while (end - first <= kMaxAxisVoxels && isFile(pattern.name(end))) {
    slices.push_back({pattern.name(end), 0});
    ++end;
  }
  for (std::uint64_t k = end + 1; k <= end + kGapLookahead; ++k)
    if (isFile(pattern.name(k)))
      throw Error(Errc::kMissingSlice,
                  fmt::format("{}: slice {} ({}) is missing but slice {} exists", input, end,
                              pattern.name(end), k));
  return slices;
}

/// The images of a directory; empty when it holds none or cannot be listed.
std::vector<std::string> imageNames(const std::string& dir, std::error_code& ec) {
  std::vector<std::string> names;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::error_code typeEc;
    if (name.starts_with('.') || !hasImageExtension(it->path()) || !it->is_regular_file(typeEc))
      continue;
    names.push_back(name);
  }
  std::sort(names.begin(), names.end(),
            [](const std::string& a, const std::string& b) { return compareNatural(a, b) < 0; });
  return names;
}

/// NAME split around its last digit run: "slice_0007.tif" -> "slice_", "0007", ".tif".
struct NumberedName {
  std::string prefix, digits, suffix;
  std::uint64_t number = 0;
};

std::optional<NumberedName> splitNumber(const std::string& name) {
  const std::size_t last = name.find_last_of("0123456789");
  if (last == std::string::npos) return std::nullopt;
  std::size_t first = last;
  while (first > 0 && isDigit(name[first - 1])) --first;
  NumberedName n{name.substr(0, first), name.substr(first, last + 1 - first), name.substr(last + 1),
                 0};
  if (n.digits.size() > kMaxNumberDigits) return std::nullopt;
  for (char c : n.digits) n.number = n.number * 10 + std::uint64_t(c - '0');
  return n;
}

/// When every name reads PREFIX<number>SUFFIX with one prefix and suffix, the
/// numbers must run without gaps or repeats; other directories are not checked.
void checkNumbering(const std::string& dir, const std::vector<std::string>& names) {
  std::vector<NumberedName> numbered;
  for (const std::string& name : names) {
    auto n = splitNumber(name);
    if (!n ||
        (!numbered.empty() && (n->prefix != numbered[0].prefix || n->suffix != numbered[0].suffix)))
      return;
    numbered.push_back(std::move(*n));
  }
  for (std::size_t i = 1; i < numbered.size(); ++i) {
    const NumberedName& prev = numbered[i - 1];
    const NumberedName& next = numbered[i];
    if (next.number == prev.number)
      throw Error(Errc::kInvalidArgument, fmt::format("{}: {} and {} both have slice number {}",
                                                      dir, names[i - 1], names[i], next.number));
    if (next.number != prev.number + 1) {
      const std::uint64_t missing = prev.number + 1;
      // Zero-padded names keep one width; unpadded ones grow with the number.
      const std::size_t width = prev.digits.size() == next.digits.size() ? prev.digits.size() : 0;
      throw Error(Errc::kMissingSlice,
                  fmt::format("{}: slice {} ({}{:0{}}{}) is missing but slice {} exists", dir,
                              missing, prev.prefix, missing, width, prev.suffix, next.number));
    }
  }
}

std::vector<Slice> directorySlices(const std::string& dir) {
  std::error_code ec;
  const std::vector<std::string> names = imageNames(dir, ec);
  if (ec) throw Error(Errc::kIo, fmt::format("{}: cannot list directory: {}", dir, ec.message()));
  if (names.empty())
    throw Error(Errc::kMissingSlice, fmt::format("{}: holds no .tif, .tiff or .png files", dir));
  checkNumbering(dir, names);
  std::vector<Slice> slices;
  for (const std::string& name : names) slices.push_back({(fs::path(dir) / name).string(), 0});
  return slices;
}

/// Everything a slice must share with slice 0.
struct SliceFormat {
  int width = 0, height = 0, channels = 0;
  OIIO::TypeDesc pixel;  // channel 0's type in the file

  static SliceFormat of(const OIIO::ImageSpec& spec) {
    return {spec.width, spec.height, spec.nchannels, spec.channelformat(0)};
  }
};

/// OpenImageIO reads and its errors, with one open file reused while consecutive
/// slices share it (the pages of one TIFF).
class SliceFiles {
 public:
  OIIO::ImageInput& open(const std::string& path) {
    if (in_ && path_ == path) return *in_;
    in_.reset();
    OIIO::geterror();  // drop any stale global message
    in_ = OIIO::ImageInput::open(path, &config());
    if (!in_) {
      const std::string why = oneLine(OIIO::geterror());
      // A file that cannot even be opened is an I/O problem; one OIIO opens but
      // cannot parse is a bad header.
      if (std::FILE* f = std::fopen(path.c_str(), "rb")) {
        std::fclose(f);
        throw Error(Errc::kBadHeader, fmt::format("{}: not a readable image: {}", path, why));
      }
      throw Error(Errc::kIo, fmt::format("{}: cannot open: {}", path, why));
    }
    path_ = path;
    return *in_;
  }

  void close() {
    in_.reset();
    path_.clear();
  }

 private:
  static const OIIO::ImageSpec& config() {
    static const OIIO::ImageSpec spec = [] {
      OIIO::ImageSpec s;
      // Keep colour channels as stored: by default OIIO premultiplies by alpha.
      s.attribute("oiio:UnassociatedAlpha", 1);
      return s;
    }();
    return spec;
  }

  std::unique_ptr<OIIO::ImageInput> in_;
  std::string path_;
};

std::optional<VoxelType> voxelTypeOf(OIIO::TypeDesc pixel) {
  switch (pixel.basetype) {
    case OIIO::TypeDesc::UINT8:
      return VoxelType::kU8;
    case OIIO::TypeDesc::UINT16:
      return VoxelType::kU16;
    case OIIO::TypeDesc::INT16:
      return VoxelType::kI16;
    case OIIO::TypeDesc::HALF:
    case OIIO::TypeDesc::FLOAT:
      return VoxelType::kF32;
    default:
      return std::nullopt;
  }
}

OIIO::TypeDesc oiioType(VoxelType t) {
  switch (t) {
    case VoxelType::kU8:
      return OIIO::TypeDesc::UINT8;
    case VoxelType::kU16:
      return OIIO::TypeDesc::UINT16;
    case VoxelType::kI16:
      return OIIO::TypeDesc::INT16;
    case VoxelType::kF32:
      break;
  }
  return OIIO::TypeDesc::FLOAT;
}

/// Throws kInconsistentSlices unless slice `z` has the format of slice 0.
void checkSameFormat(const SliceFormat& got, const SliceFormat& want, std::uint64_t z,
                     const std::string& path) {
  if (got.width != want.width || got.height != want.height)
    throw Error(Errc::kInconsistentSlices,
                fmt::format("{}: slice {} is {}x{}, expected {}x{} like slice 0", path, z,
                            got.width, got.height, want.width, want.height));
  if (got.channels != want.channels)
    throw Error(Errc::kInconsistentSlices,
                fmt::format("{}: slice {} has {} channels, expected {} like slice 0", path, z,
                            got.channels, want.channels));
  if (got.pixel != want.pixel)
    throw Error(Errc::kInconsistentSlices,
                fmt::format("{}: slice {} is {}, expected {} like slice 0", path, z,
                            got.pixel.c_str(), want.pixel.c_str()));
}

class ImageStackSource final : public VolumeSource {
 public:
  ImageStackSource(std::vector<Slice> slices, const SliceFormat& format, VolumeDesc desc)
      : slices_(std::move(slices)), format_(format), desc_(std::move(desc)) {}

  const VolumeDesc& desc() const override { return desc_; }

  void readSlab(std::uint64_t z0, std::uint64_t count, std::span<std::byte> out) override {
    VS_CHECK_LE(z0 + count, desc_.dims.z);
    VS_CHECK_EQ(out.size(), count * desc_.sliceBytes());
    const OIIO::TypeDesc want = oiioType(desc_.type);
    for (std::uint64_t k = 0; k < count; ++k) {
      const std::uint64_t z = z0 + k;
      const Slice& slice = slices_[z];
      OIIO::ImageInput& in = files_.open(slice.path);
      // The file may have changed since open(): recheck before OIIO writes
      // width x height voxels into the slab.
      const OIIO::ImageSpec spec = in.spec_dimensions(slice.subimage);
      checkSameFormat(SliceFormat::of(spec), format_, z, slice.path);
      std::byte* dst = out.data() + k * desc_.sliceBytes();
      if (!in.read_image(slice.subimage, 0, 0, 1, want, dst))
        throw Error(Errc::kIo, fmt::format("{}: cannot read slice {}: {}", slice.path, z,
                                           oneLine(in.geterror())));
    }
    files_.close();  // a long build should not hold a descriptor per source
  }

 private:
  std::vector<Slice> slices_;
  SliceFormat format_;
  VolumeDesc desc_;
  SliceFiles files_;
};

class ImageStackImporter final : public Importer {
 public:
  std::string_view id() const override { return "image-stack"; }

  bool accepts(const std::string& input, const ImportOptions&) const override {
    if (parsePattern(input)) return true;
    std::error_code ec;
    if (fs::is_directory(input, ec)) return !imageNames(input, ec).empty();
    return hasImageExtension(input);
  }

  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options) const override {
    SliceFiles files;
    std::vector<Slice> slices;
    std::error_code ec;
    if (auto pattern = parsePattern(input)) {
      slices = patternSlices(input, *pattern);
    } else if (fs::is_directory(input, ec)) {
      slices = directorySlices(input);
    } else {
      OIIO::ImageInput& in = files.open(input);
      int pages = 0;
      while (std::uint64_t(pages) <= kMaxAxisVoxels && in.seek_subimage(pages, 0)) ++pages;
      in.geterror();  // the failed seek past the last page is not an error
      if (pages == 0)
        throw Error(Errc::kBadHeader, fmt::format("{}: image has no subimages", input));
      for (int page = 0; page < pages; ++page) slices.push_back({input, page});
    }

    const OIIO::ImageSpec first = files.open(slices[0].path).spec_dimensions(slices[0].subimage);
    const SliceFormat format = SliceFormat::of(first);
    if (first.depth > 1)
      throw Error(Errc::kUnsupportedType,
                  fmt::format("{}: is a 3D image (depth {}); a stack needs 2D slices",
                              slices[0].path, first.depth));
    const std::optional<VoxelType> type = voxelTypeOf(format.pixel);
    if (!type)
      throw Error(Errc::kUnsupportedType,
                  fmt::format("{}: pixel type {} is not supported (uint8, uint16, int16, half, "
                              "float are)",
                              slices[0].path, format.pixel.c_str()));
    if (format.width <= 0 || format.height <= 0 || format.channels <= 0)
      throw Error(Errc::kBadHeader,
                  fmt::format("{}: image is {}x{} with {} channels", slices[0].path, format.width,
                              format.height, format.channels));

    VolumeDesc desc;
    desc.dims = {std::uint64_t(format.width), std::uint64_t(format.height), slices.size()};
    validateDims(desc.dims, input);
    for (std::size_t z = 1; z < slices.size(); ++z) {
      const OIIO::ImageSpec spec = files.open(slices[z].path).spec_dimensions(slices[z].subimage);
      checkSameFormat(SliceFormat::of(spec), format, z, slices[z].path);
    }
    desc.type = *type;
    desc.spacing = options.spacing.value_or(std::array{1.0, 1.0, 1.0});
    desc.source = input;
    desc.format = "image-stack";
    return std::make_unique<ImageStackSource>(std::move(slices), format, std::move(desc));
  }
};

}  // namespace

std::unique_ptr<Importer> makeImageStackImporter() {
  return std::make_unique<ImageStackImporter>();
}

}  // namespace volstream::brickstore
