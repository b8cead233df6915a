// Placeholder until the importer lands; registered so the registry links.
#include <volstream/brickstore/importer.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {
class ImageStackImporter final : public Importer {
 public:
  std::string_view id() const override { return "image-stack"; }
  bool accepts(const std::string&, const ImportOptions&) const override { return false; }
  std::unique_ptr<VolumeSource> open(const std::string& input, const ImportOptions&) const override {
    throw Error(Errc::kUnknownFormat, input + ": image_stack importer not built");
  }
};
}  // namespace
std::unique_ptr<Importer> makeImageStackImporter() { return std::make_unique<ImageStackImporter>(); }
}  // namespace volstream::brickstore
