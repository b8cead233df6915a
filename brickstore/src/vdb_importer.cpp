// Placeholder until the importer lands; registered so the registry links.
#include <volstream/brickstore/importer.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {
class VdbImporter final : public Importer {
 public:
  std::string_view id() const override { return "vdb"; }
  bool accepts(const std::string&, const ImportOptions&) const override { return false; }
  std::unique_ptr<VolumeSource> open(const std::string& input, const ImportOptions&) const override {
    throw Error(Errc::kUnknownFormat, input + ": vdb importer not built");
  }
};
}  // namespace
std::unique_ptr<Importer> makeVdbImporter() { return std::make_unique<VdbImporter>(); }
}  // namespace volstream::brickstore
