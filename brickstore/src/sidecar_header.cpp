// NRRD (.nhdr) and MetaImage (.mhd) sidecar parsing. Both are line-oriented
// text; the parsers collect the fields volstream needs (per-line checks, with
// the line number in the message), then validate them together.
//
// NRRD fields read (teem.sourceforge.net/nrrd/format.html, NRRD0001-0005):
//   | field            | accepted                                               |
//   |------------------|--------------------------------------------------------|
//   | type             | uint8/uchar..., int8, uint16, int16, float, double     |
//   | dimension, sizes | up to 16 axes; axes past the third must have size 1    |
//   | endian           | little, big (required for multi-byte types)            |
//   | encoding         | raw, gzip (gz)                                         |
//   | spacings         | one per axis; else lengths of "space directions"       |
//   | data file        | one file name (LIST and patterns are rejected)         |
//   | byte skip        | >= -1 (-1: voxels end the file; raw only)              |
//   | line skip        | 0 only                                                 |
// MetaImage keys read (ITK MetaIO): ObjectType, NDims, DimSize, ElementType,
// ElementSpacing / ElementSize, BinaryDataByteOrderMSB / ElementByteOrderMSB,
// BinaryData, CompressedData, ElementNumberOfChannels, HeaderSize,
// ElementDataFile (last: the header ends there).
#include "sidecar_header.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <map>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore::detail {
namespace {

constexpr int kMaxAxes = 16;
constexpr std::size_t kMaxQuotedValue = 60;  // how much of a bad value a message repeats

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out)
    if (c >= 'A' && c <= 'Z') c = char(c - 'A' + 'a');
  return out;
}

bool endsWithIgnoringCase(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && lower(s.substr(s.size() - suffix.size())) == suffix;
}

std::string_view trim(std::string_view s) {
  const auto isSpace = [](char c) {
    return c == ' ' || c == '\t' || c == '\r' || c == '\f' || c == '\v';
  };
  while (!s.empty() && isSpace(s.front())) s.remove_prefix(1);
  while (!s.empty() && isSpace(s.back())) s.remove_suffix(1);
  return s;
}

// A value quoted in a message: shortened, non-printable bytes escaped, so the
// message stays one line whatever the header holds.
std::string quoted(std::string_view s) {
  std::string out = "'";
  for (std::size_t i = 0; i < s.size() && i < kMaxQuotedValue; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f)
      out += char(c);
    else
      out += fmt::format("\\x{:02x}", c);
  }
  if (s.size() > kMaxQuotedValue) out += "...";
  return out + "'";
}

std::vector<std::string_view> splitWords(std::string_view s) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && (s[i] == ' ' || s[i] == '\t')) ++i;
    const std::size_t start = i;
    while (i < s.size() && s[i] != ' ' && s[i] != '\t') ++i;
    if (i > start) out.push_back(s.substr(start, i - start));
  }
  return out;
}

std::optional<std::int64_t> parseInt(std::string_view s) {
  std::int64_t v = 0;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || p != s.data() + s.size()) return std::nullopt;
  return v;
}

std::optional<double> parseDouble(std::string_view s) {
  double v = 0;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || p != s.data() + s.size()) return std::nullopt;
  return v;
}

double usableSpacing(double v) {
  v = std::fabs(v);
  return std::isfinite(v) && v > 0 ? v : 1.0;
}

/// Shared by both formats: errors with "PATH:LINE:" and the checks of the
/// collected fields.
class Parser {
 public:
  explicit Parser(const std::string& path) : path_(path) {}

  [[noreturn]] void fail(Errc code, const std::string& why) const {
    throw Error(code, line_ > 0 ? fmt::format("{}:{}: {}", path_, line_, why)
                                : fmt::format("{}: {}", path_, why));
  }

  void setLine(int line) { line_ = line; }

  // Marks `field` as seen; a second occurrence is an error.
  void once(const std::string& field) {
    if (!seen_.emplace(field, line_).second)
      fail(Errc::kBadHeader,
           fmt::format("field '{}' appears twice (first on line {})", field, seen_[field]));
  }

  std::vector<std::uint64_t> sizes(std::string_view field, std::string_view value) {
    std::vector<std::uint64_t> out;
    for (std::string_view w : splitWords(value)) {
      const auto v = parseInt(w);
      if (!v) fail(Errc::kBadHeader, fmt::format("{}: {} is not a valid extent", field, quoted(w)));
      if (*v < 1) fail(Errc::kBadHeader, fmt::format("{}: extent {} is not positive", field, *v));
      out.push_back(std::uint64_t(*v));
    }
    return out;
  }

  std::vector<double> numbers(std::string_view field, std::string_view value) {
    std::vector<double> out;
    for (std::string_view w : splitWords(value)) {
      const auto v = parseDouble(w);
      if (!v) fail(Errc::kBadHeader, fmt::format("{}: {} is not a number", field, quoted(w)));
      out.push_back(*v);
    }
    return out;
  }

  int axisCount(std::string_view field, std::string_view value) {
    const auto v = parseInt(value);
    if (!v || *v < 1 || *v > kMaxAxes)
      fail(Errc::kBadHeader,
           fmt::format("{} {} is not an axis count from 1 to {}", field, quoted(value), kMaxAxes));
    return int(*v);
  }

  std::optional<std::uint64_t> headerBytes(std::string_view field, std::string_view value) {
    const auto v = parseInt(value);
    if (!v || *v < -1)
      fail(Errc::kBadHeader,
           fmt::format("{} {} is not a byte count (or -1 for 'the voxels end the file')", field,
                       quoted(value)));
    if (*v == -1) return std::nullopt;
    return std::uint64_t(*v);
  }

  // Rejects data split over several files, which volstream does not read.
  void singleDataFile(std::string_view field, std::string_view value) {
    const std::string v = lower(value);
    if (v == "list" || v.starts_with("list ") || v.find('%') != std::string::npos)
      fail(Errc::kUnsupportedType,
           fmt::format("{} {}: data split over several files is not supported; name one file",
                       field, quoted(value)));
    if (value.empty()) fail(Errc::kBadHeader, fmt::format("{} is empty", field));
  }

  // Axis sizes (and spacings) to the three axes volstream has: later axes must be 1.
  Dims dims(std::string_view field, const std::vector<std::uint64_t>& sizes, int axes) {
    if (int(sizes.size()) != axes)
      fail(Errc::kBadHeader,
           fmt::format("{} lists {} extents for {} axes", field, sizes.size(), axes));
    for (int i = 3; i < axes; ++i)
      if (sizes[std::size_t(i)] != 1)
        fail(Errc::kUnsupportedType,
             fmt::format("{} has {} axes and axis {} has size {}: only scalar 3D volumes are "
                         "supported (axes past the third must have size 1)",
                         field, axes, i + 1, sizes[std::size_t(i)]));
    Dims d{1, 1, 1};
    if (axes > 0) d.x = sizes[0];
    if (axes > 1) d.y = sizes[1];
    if (axes > 2) d.z = sizes[2];
    return d;
  }

  void require(bool present, std::string_view field) {
    if (!present) fail(Errc::kBadHeader, fmt::format("missing required field '{}'", field));
  }

 private:
  const std::string& path_;
  int line_ = 0;
  std::map<std::string, int> seen_;
};

// Splits text into lines, stripping a trailing '\r'; calls fn(lineNumber, line)
// until fn returns false.
template <typename F>
void forEachLine(std::string_view text, F&& fn) {
  int number = 0;
  while (!text.empty()) {
    const std::size_t end = text.find('\n');
    std::string_view line = text.substr(0, end);
    text.remove_prefix(end == std::string_view::npos ? text.size() : end + 1);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (!fn(++number, line)) return;
  }
}

// A field's value and the line it was on, for messages about it.
struct Field {
  std::string_view value;
  int line = 0;
};

struct TypeName {
  std::string_view name;
  std::optional<StoredType> stored;  // nullopt: known but not supported
};

// NRRD's type names (format.html, "type"), lower case.
constexpr TypeName kNrrdTypes[] = {
    {"signed char", StoredType::kI8},
    {"int8", StoredType::kI8},
    {"int8_t", StoredType::kI8},
    {"uchar", StoredType::kU8},
    {"unsigned char", StoredType::kU8},
    {"uint8", StoredType::kU8},
    {"uint8_t", StoredType::kU8},
    {"short", StoredType::kI16},
    {"short int", StoredType::kI16},
    {"signed short", StoredType::kI16},
    {"signed short int", StoredType::kI16},
    {"int16", StoredType::kI16},
    {"int16_t", StoredType::kI16},
    {"ushort", StoredType::kU16},
    {"unsigned short", StoredType::kU16},
    {"unsigned short int", StoredType::kU16},
    {"uint16", StoredType::kU16},
    {"uint16_t", StoredType::kU16},
    {"float", StoredType::kF32},
    {"double", StoredType::kF64},
    {"int", std::nullopt},
    {"signed int", std::nullopt},
    {"int32", std::nullopt},
    {"int32_t", std::nullopt},
    {"uint", std::nullopt},
    {"unsigned int", std::nullopt},
    {"uint32", std::nullopt},
    {"uint32_t", std::nullopt},
    {"longlong", std::nullopt},
    {"long long", std::nullopt},
    {"long long int", std::nullopt},
    {"signed long long", std::nullopt},
    {"signed long long int", std::nullopt},
    {"int64", std::nullopt},
    {"int64_t", std::nullopt},
    {"ulonglong", std::nullopt},
    {"unsigned long long", std::nullopt},
    {"unsigned long long int", std::nullopt},
    {"uint64", std::nullopt},
    {"uint64_t", std::nullopt},
    {"block", std::nullopt},
};

constexpr TypeName kMetaTypes[] = {
    {"met_uchar", StoredType::kU8},   {"met_char", StoredType::kI8},
    {"met_ushort", StoredType::kU16}, {"met_short", StoredType::kI16},
    {"met_float", StoredType::kF32},  {"met_double", StoredType::kF64},
};

constexpr std::string_view kNrrdSupportedTypes =
    "uint8 (uchar), int8, uint16 (ushort), int16 (short), float, double";
constexpr std::string_view kMetaSupportedTypes =
    "MET_UCHAR, MET_CHAR, MET_USHORT, MET_SHORT, MET_FLOAT, MET_DOUBLE";

// Length of each "(a,b,c)" vector of NRRD "space directions" ("none" for a
// non-spatial axis gives nullopt).
std::vector<std::optional<double>> directionLengths(Parser& p, std::string_view value) {
  std::vector<std::optional<double>> out;
  for (std::string_view w : splitWords(value)) {
    if (lower(w) == "none") {
      out.push_back(std::nullopt);
      continue;
    }
    if (w.size() < 2 || w.front() != '(' || w.back() != ')')
      p.fail(Errc::kBadHeader,
             fmt::format("space directions: {} is not a vector like (1,0,0) or none", quoted(w)));
    std::string_view inner = w.substr(1, w.size() - 2);
    double sum = 0;
    int components = 0;
    while (true) {
      const std::size_t comma = inner.find(',');
      const auto v = parseDouble(trim(inner.substr(0, comma)));
      if (!v || ++components > kMaxAxes)
        p.fail(Errc::kBadHeader,
               fmt::format("space directions: {} is not a vector like (1,0,0) or none", quoted(w)));
      sum += *v * *v;
      if (comma == std::string_view::npos) break;
      inner.remove_prefix(comma + 1);
    }
    out.push_back(std::sqrt(sum));
  }
  return out;
}

SidecarHeader parseNrrd(std::string_view text, const std::string& path) {
  Parser p(path);
  SidecarHeader h;
  std::optional<Field> type, endian, encoding, dataFile, sizes, spacings, directions;
  std::optional<int> dimension;
  bool magicSeen = false;

  forEachLine(text, [&](int number, std::string_view line) {
    p.setLine(number);
    if (number == 1) {
      const bool ok =
          line.size() == 8 && line.starts_with("NRRD000") && line[7] >= '1' && line[7] <= '5';
      if (!ok)
        p.fail(Errc::kBadHeader,
               fmt::format("not a NRRD header: the first line is {}, expected NRRD0001 to "
                           "NRRD0005",
                           quoted(line)));
      magicSeen = true;
      return true;
    }
    if (line.empty()) return false;  // a blank line ends the header
    if (line.front() == '#') return true;
    const std::size_t colon = line.find(": ");
    const std::size_t keyValue = line.find(":=");
    if (keyValue != std::string_view::npos && (colon == std::string_view::npos || keyValue < colon))
      return true;  // "key:=value" metadata, not a field
    if (colon == std::string_view::npos)
      p.fail(Errc::kBadHeader,
             fmt::format("expected 'field: value' or 'key:=value', found {}", quoted(line)));
    const std::string field = lower(trim(line.substr(0, colon)));
    const std::string_view value = trim(line.substr(colon + 2));
    auto take = [&](std::optional<Field>& slot, const std::string& name) {
      p.once(name);
      slot = Field{value, number};
    };
    if (field == "type") {
      take(type, field);
    } else if (field == "dimension") {
      p.once(field);
      dimension = p.axisCount(field, value);
    } else if (field == "sizes") {
      take(sizes, field);
    } else if (field == "endian") {
      take(endian, field);
    } else if (field == "encoding") {
      take(encoding, field);
    } else if (field == "spacings") {
      take(spacings, field);
    } else if (field == "space directions") {
      take(directions, field);
    } else if (field == "data file" || field == "datafile") {
      take(dataFile, "data file");
      p.singleDataFile("data file", value);
    } else if (field == "byte skip" || field == "byteskip") {
      p.once("byte skip");
      h.headerBytes = p.headerBytes("byte skip", value);
    } else if (field == "line skip" || field == "lineskip") {
      p.once("line skip");
      if (parseInt(value) != std::optional<std::int64_t>(0))
        p.fail(Errc::kUnsupportedType,
               fmt::format("line skip {} is not supported (only 0); use byte skip", quoted(value)));
    }
    // Every other field (content, space, kinds, centers, units, ...) does not
    // change how the voxels are read, and is ignored.
    return true;
  });
  p.setLine(0);
  if (!magicSeen) p.fail(Errc::kBadHeader, "empty file, expected a NRRD header");
  p.require(type.has_value(), "type");
  p.require(dimension.has_value(), "dimension");
  p.require(sizes.has_value(), "sizes");
  p.require(encoding.has_value(), "encoding");
  p.require(dataFile.has_value(), "data file");

  p.setLine(type->line);
  const std::string typeName = lower(type->value);
  const TypeName* t = nullptr;
  for (const TypeName& candidate : kNrrdTypes)
    if (candidate.name == typeName) t = &candidate;
  if (!t)
    p.fail(Errc::kBadHeader,
           fmt::format("unknown type {} (accepted: {})", quoted(type->value), kNrrdSupportedTypes));
  if (!t->stored)
    p.fail(Errc::kUnsupportedType, fmt::format("type {} is not supported (supported: {})",
                                               quoted(type->value), kNrrdSupportedTypes));
  h.stored = *t->stored;

  p.setLine(encoding->line);
  const std::string enc = lower(encoding->value);
  if (enc == "raw") {
    h.encoding = SidecarEncoding::kRaw;
  } else if (enc == "gzip" || enc == "gz") {
    h.encoding = SidecarEncoding::kGzip;
  } else if (enc == "txt" || enc == "text" || enc == "ascii" || enc == "hex" || enc == "bz2" ||
             enc == "bzip2") {
    p.fail(Errc::kUnsupportedType,
           fmt::format("encoding {} is not supported (supported: raw, gzip)",
                       quoted(encoding->value)));
  } else {
    p.fail(Errc::kBadHeader,
           fmt::format("unknown encoding {} (accepted: raw, gzip)", quoted(encoding->value)));
  }
  p.setLine(0);
  if (!h.headerBytes && h.encoding != SidecarEncoding::kRaw)
    p.fail(Errc::kBadHeader, "byte skip -1 is only valid with raw encoding");

  if (endian) {
    p.setLine(endian->line);
    const std::string e = lower(endian->value);
    if (e == "little")
      h.endian = Endian::kLittle;
    else if (e == "big")
      h.endian = Endian::kBig;
    else
      p.fail(Errc::kBadHeader,
             fmt::format("unknown endian {} (accepted: little, big)", quoted(endian->value)));
  } else if (storedBytes(h.stored) > 1) {
    p.fail(Errc::kBadHeader,
           fmt::format("missing field 'endian', required for type {}", quoted(type->value)));
  }

  p.setLine(sizes->line);
  h.dims = p.dims("sizes", p.sizes("sizes", sizes->value), *dimension);
  if (spacings) {
    p.setLine(spacings->line);
    const std::vector<double> s = p.numbers("spacings", spacings->value);
    if (int(s.size()) != *dimension)
      p.fail(Errc::kBadHeader,
             fmt::format("spacings lists {} values for {} axes", s.size(), *dimension));
    for (std::size_t i = 0; i < 3 && i < s.size(); ++i) h.spacing[i] = usableSpacing(s[i]);
  } else if (directions) {
    p.setLine(directions->line);
    const auto lengths = directionLengths(p, directions->value);
    if (int(lengths.size()) != *dimension)
      p.fail(Errc::kBadHeader, fmt::format("space directions lists {} vectors for {} axes",
                                           lengths.size(), *dimension));
    for (std::size_t i = 0; i < 3 && i < lengths.size(); ++i)
      h.spacing[i] = usableSpacing(lengths[i].value_or(1.0));
  }
  p.setLine(0);
  validateDims(h.dims, path);
  h.dataFile = std::string(dataFile->value);
  return h;
}

bool parseBool(Parser& p, std::string_view key, std::string_view value) {
  const std::string v = lower(value);
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  p.fail(Errc::kBadHeader, fmt::format("{} = {}: expected True or False", key, quoted(value)));
}

SidecarHeader parseMetaImage(std::string_view text, const std::string& path) {
  Parser p(path);
  SidecarHeader h;
  std::optional<int> ndims;
  std::optional<std::string_view> dimSize, elementType, spacing, size, dataFile;
  int dimSizeLine = 0, spacingLine = 0, sizeLine = 0, typeLine = 0;
  bool msbSeen = false;

  forEachLine(text, [&](int number, std::string_view line) {
    p.setLine(number);
    const std::string_view t = trim(line);
    if (t.empty() || t.front() == '#') return true;
    const std::size_t eq = t.find('=');
    if (eq == std::string_view::npos)
      p.fail(Errc::kBadHeader, fmt::format("expected 'Key = Value', found {}", quoted(t)));
    const std::string key = lower(trim(t.substr(0, eq)));
    const std::string_view value = trim(t.substr(eq + 1));
    if (key.empty())
      p.fail(Errc::kBadHeader, fmt::format("expected 'Key = Value', found {}", quoted(t)));
    if (key == "objecttype") {
      p.once("ObjectType");
      if (lower(value) != "image")
        p.fail(Errc::kUnsupportedType,
               fmt::format("ObjectType {} is not supported (only Image)", quoted(value)));
    } else if (key == "ndims") {
      p.once("NDims");
      ndims = p.axisCount("NDims", value);
    } else if (key == "dimsize") {
      p.once("DimSize");
      dimSize = value;
      dimSizeLine = number;
    } else if (key == "elementtype") {
      p.once("ElementType");
      elementType = value;
      typeLine = number;
    } else if (key == "elementspacing") {
      p.once("ElementSpacing");
      spacing = value;
      spacingLine = number;
    } else if (key == "elementsize") {
      p.once("ElementSize");
      size = value;
      sizeLine = number;
    } else if (key == "binarydatabyteordermsb" || key == "elementbyteordermsb") {
      // Writers may give both spellings; they must then agree.
      const char* name =
          key == "binarydatabyteordermsb" ? "BinaryDataByteOrderMSB" : "ElementByteOrderMSB";
      p.once(name);
      const bool msb = parseBool(p, name, value);
      if (msbSeen && msb != (h.endian == Endian::kBig))
        p.fail(Errc::kBadHeader, "BinaryDataByteOrderMSB and ElementByteOrderMSB disagree");
      msbSeen = true;
      h.endian = msb ? Endian::kBig : Endian::kLittle;
    } else if (key == "binarydata") {
      p.once("BinaryData");
      if (!parseBool(p, "BinaryData", value))
        p.fail(Errc::kUnsupportedType, "BinaryData = False (ASCII voxels) is not supported");
    } else if (key == "compresseddata") {
      p.once("CompressedData");
      if (parseBool(p, "CompressedData", value))
        p.fail(Errc::kUnsupportedType,
               "CompressedData = True (zlib-compressed voxels) is not supported; write the "
               "MetaImage uncompressed");
    } else if (key == "elementnumberofchannels") {
      p.once("ElementNumberOfChannels");
      if (parseInt(value) != std::optional<std::int64_t>(1))
        p.fail(Errc::kUnsupportedType,
               fmt::format("ElementNumberOfChannels {} is not supported (only 1)", quoted(value)));
    } else if (key == "headersize") {
      p.once("HeaderSize");
      h.headerBytes = p.headerBytes("HeaderSize", value);
    } else if (key == "elementdatafile") {
      p.once("ElementDataFile");
      if (lower(value) == "local")
        p.fail(Errc::kUnsupportedType,
               "ElementDataFile = LOCAL (voxels inside the header file, .mha) is not supported");
      p.singleDataFile("ElementDataFile", value);
      dataFile = value;
      return false;  // MetaIO: ElementDataFile is the last field
    }
    // Other keys (Offset, TransformMatrix, AnatomicalOrientation, ...) do not
    // change how the voxels are read, and are ignored.
    return true;
  });
  p.setLine(0);
  p.require(ndims.has_value(), "NDims");
  p.require(dimSize.has_value(), "DimSize");
  p.require(elementType.has_value(), "ElementType");
  p.require(dataFile.has_value(), "ElementDataFile");

  p.setLine(typeLine);
  const std::string typeName = lower(*elementType);
  const TypeName* t = nullptr;
  for (const TypeName& candidate : kMetaTypes)
    if (candidate.name == typeName) t = &candidate;
  if (!t) {
    // Other MET_ types (MET_INT, MET_ULONG, arrays, ...) exist but are not read.
    p.fail(typeName.starts_with("met_") ? Errc::kUnsupportedType : Errc::kBadHeader,
           fmt::format("{} ElementType {} (supported: {})",
                       typeName.starts_with("met_") ? "unsupported" : "unknown",
                       quoted(*elementType), kMetaSupportedTypes));
  }
  h.stored = *t->stored;

  p.setLine(dimSizeLine);
  h.dims = p.dims("DimSize", p.sizes("DimSize", *dimSize), *ndims);
  if (spacing || size) {
    p.setLine(spacing ? spacingLine : sizeLine);
    const char* name = spacing ? "ElementSpacing" : "ElementSize";
    const std::vector<double> s = p.numbers(name, spacing ? *spacing : *size);
    if (int(s.size()) != *ndims)
      p.fail(Errc::kBadHeader,
             fmt::format("{} lists {} values for {} axes", name, s.size(), *ndims));
    for (std::size_t i = 0; i < 3 && i < s.size(); ++i) h.spacing[i] = usableSpacing(s[i]);
  }
  p.setLine(0);
  validateDims(h.dims, path);
  h.dataFile = std::string(*dataFile);
  return h;
}

}  // namespace

std::optional<SidecarKind> sidecarKindForPath(std::string_view path) {
  if (endsWithIgnoringCase(path, ".nhdr")) return SidecarKind::kNrrd;
  if (endsWithIgnoringCase(path, ".mhd")) return SidecarKind::kMetaImage;
  return std::nullopt;
}

SidecarHeader parseSidecarHeader(std::string_view text, const std::string& path, SidecarKind kind) {
  if (text.size() > kMaxSidecarBytes)
    throw Error(Errc::kBadHeader,
                fmt::format("{}: header is {} bytes, more than the {} a sidecar may have", path,
                            text.size(), kMaxSidecarBytes));
  return kind == SidecarKind::kNrrd ? parseNrrd(text, path) : parseMetaImage(text, path);
}

}  // namespace volstream::brickstore::detail
