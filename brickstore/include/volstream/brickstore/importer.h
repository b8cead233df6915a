// Importers (volume formats) and their registry, by string id.
#pragma once

#include <array>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <volstream/brickstore/volume_source.h>

namespace volstream::brickstore {

enum class Endian { kLittle, kBig };

/// What the command line may say about an input beyond its path.
struct ImportOptions {
  std::optional<Dims> dims;                      ///< raw: required unless a sidecar gives it
  std::optional<VoxelType> type;                 ///< raw: required unless a sidecar gives it
  Endian endian = Endian::kLittle;               ///< raw
  std::optional<std::array<double, 3>> spacing;  ///< overrides what the file says
  std::uint64_t headerBytes = 0;                 ///< raw: bytes to skip at the start
};

/// One volume format. Implementations are stateless; open() returns a source.
class Importer {
 public:
  virtual ~Importer() = default;
  /// Registry id, e.g. "nifti".
  virtual std::string_view id() const = 0;
  /// True if this importer claims `input` (by prefix, extension or contents).
  virtual bool accepts(const std::string& input, const ImportOptions& options) const = 0;
  /// Opens `input`; throws Error with a one-line message naming it on bad input.
  virtual std::unique_ptr<VolumeSource> open(const std::string& input,
                                             const ImportOptions& options) const = 0;
};

/// An explicit registry (no hidden global): tests build one, add what they need,
/// and throw it away.
class ImporterRegistry {
 public:
  /// A registry holding every built-in importer: phantom, nifti, vdb, image-stack,
  /// raw (vdb and image-stack as stand-ins that load the formats module).
  static ImporterRegistry withBuiltins();

  void add(std::unique_ptr<Importer> importer);
  const Importer* find(std::string_view id) const;
  std::vector<std::string_view> ids() const;

  /// Opens `input` with the first importer that accepts it, in registration order.
  /// Throws Error(kUnknownFormat) naming the input and the formats tried.
  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options = {}) const;

 private:
  std::vector<std::unique_ptr<Importer>> importers_;
};

// The built-in importers, for registries assembled by hand.
std::unique_ptr<Importer> makePhantomImporter();
std::unique_ptr<Importer> makeRawImporter();
std::unique_ptr<Importer> makeNiftiImporter();
// These two are defined in the formats module (libvolstream_formats.so,
// format_module.h): link volstream::formats to call them, or let
// withBuiltins() load the module on first use.
std::unique_ptr<Importer> makeVdbImporter();
std::unique_ptr<Importer> makeImageStackImporter();

}  // namespace volstream::brickstore
