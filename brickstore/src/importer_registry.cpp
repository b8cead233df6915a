#include <volstream/brickstore/importer.h>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/format_module.h>

namespace volstream::brickstore {

ImporterRegistry ImporterRegistry::withBuiltins() {
  ImporterRegistry r;
  // Order matters: the first importer that accepts an input opens it. Raw comes
  // last because it accepts any file once --dims/--type are given. The vdb and
  // image-stack importers load the formats module when first asked.
  r.add(makePhantomImporter());
  r.add(makeNiftiImporter());
  r.add(makeDeferredVdbImporter());
  r.add(makeDeferredImageStackImporter());
  r.add(makeRawImporter());
  return r;
}

void ImporterRegistry::add(std::unique_ptr<Importer> importer) {
  importers_.push_back(std::move(importer));
}

const Importer* ImporterRegistry::find(std::string_view id) const {
  for (const auto& i : importers_)
    if (i->id() == id) return i.get();
  return nullptr;
}

std::vector<std::string_view> ImporterRegistry::ids() const {
  std::vector<std::string_view> out;
  for (const auto& i : importers_) out.push_back(i->id());
  return out;
}

std::unique_ptr<VolumeSource> ImporterRegistry::open(const std::string& input,
                                                     const ImportOptions& options) const {
  for (const auto& i : importers_)
    if (i->accepts(input, options)) return i->open(input, options);
  const std::string moduleError = formatModuleLoadError();
  throw Error(Errc::kUnknownFormat,
              fmt::format("{}: cannot tell the format (tried {}); a raw file needs --dims X Y Z "
                          "and --type u8|u16|i16|f32, or a .nhdr/.mhd sidecar{}",
                          input, fmt::join(ids(), ", "),
                          moduleError.empty() ? "" : "; and " + moduleError));
}

}  // namespace volstream::brickstore
