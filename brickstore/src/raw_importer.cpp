// Placeholder until the importer lands; registered so the registry links.
#include <volstream/brickstore/importer.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {
class RawImporter final : public Importer {
 public:
  std::string_view id() const override { return "raw"; }
  bool accepts(const std::string&, const ImportOptions&) const override { return false; }
  std::unique_ptr<VolumeSource> open(const std::string& input, const ImportOptions&) const override {
    throw Error(Errc::kUnknownFormat, input + ": raw importer not built");
  }
};
}  // namespace
std::unique_ptr<Importer> makeRawImporter() { return std::make_unique<RawImporter>(); }
}  // namespace volstream::brickstore
