// Loading the formats module (libvolstream_formats.so) on first use, and the
// registry's stand-ins for its importers. See format_module.h.
#include <volstream/brickstore/format_module.h>

#include <dlfcn.h>

#include <cstdlib>
#include <filesystem>
#include <mutex>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {

constexpr const char* kModuleFile = "libvolstream_formats.so";

struct LoadState {
  std::mutex mutex;
  const FormatModule* module = nullptr;
  std::string error;
};

LoadState& loadState() {
  static LoadState state;
  return state;
}

/// Loads the module or returns why not; call with the state's mutex held.
const FormatModule* loadLocked(LoadState& state) {
  if (state.module) return state.module;
  const std::string path = formatModulePath();
  // RTLD_NODELETE: importers and their sources outlive any handle we could close.
  void* handle = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
  if (!handle) {
    const char* why = dlerror();
    state.error =
        fmt::format("cannot load the formats module {} ({})", path, why ? why : "unknown reason");
    return nullptr;
  }
  using Entry = const FormatModule* (*)();
  const auto entry = reinterpret_cast<Entry>(dlsym(handle, kFormatModuleSymbol));
  const FormatModule* module = entry ? entry() : nullptr;
  if (!module || module->abiVersion != kFormatModuleAbi || !module->makeVdbImporter ||
      !module->makeImageStackImporter || !module->writeImage) {
    state.error = fmt::format("{} is not a formats module of this build (ABI {} expected)", path,
                              kFormatModuleAbi);
    return nullptr;
  }
  state.error.clear();
  state.module = module;
  return module;
}

const FormatModule* tryFormatModule() {
  LoadState& state = loadState();
  const std::lock_guard lock(state.mutex);
  return loadLocked(state);
}

using MakeImporter = std::unique_ptr<Importer> (*)();
using Maker = MakeImporter FormatModule::*;

class DeferredImporter final : public Importer {
 public:
  DeferredImporter(std::string_view id, Maker maker) : id_(id), maker_(maker) {}

  std::string_view id() const override { return id_; }

  bool accepts(const std::string& input, const ImportOptions& options) const override {
    const Importer* real = tryReal();
    return real && real->accepts(input, options);
  }

  std::unique_ptr<VolumeSource> open(const std::string& input,
                                     const ImportOptions& options) const override {
    const Importer* real = tryReal();
    if (!real)
      throw Error(Errc::kUnsupportedType,
                  fmt::format("{}: the {} importer is in the formats module: {}", input, id_,
                              formatModuleLoadError()));
    return real->open(input, options);
  }

 private:
  const Importer* tryReal() const {
    const std::lock_guard lock(mutex_);
    if (!real_)
      if (const FormatModule* module = tryFormatModule()) real_ = (module->*maker_)();
    return real_.get();
  }

  std::string_view id_;
  Maker maker_;
  mutable std::mutex mutex_;
  mutable std::unique_ptr<Importer> real_;
};

}  // namespace

std::string formatModulePath() {
  if (const char* env = std::getenv("VOLSTREAM_FORMATS_MODULE"); env && *env) return env;
#ifdef VS_FORMATS_MODULE_PATH
  std::error_code ec;
  if (std::filesystem::exists(VS_FORMATS_MODULE_PATH, ec)) return VS_FORMATS_MODULE_PATH;
#endif
  // Beside this library: a bundle carried without its build tree.
  Dl_info info{};
  if (dladdr(reinterpret_cast<const void*>(&formatModulePath), &info) && info.dli_fname)
    return (std::filesystem::path(info.dli_fname).parent_path() / kModuleFile).string();
  return kModuleFile;
}

const FormatModule& formatModule() {
  LoadState& state = loadState();
  const std::lock_guard lock(state.mutex);
  if (const FormatModule* module = loadLocked(state)) return *module;
  throw Error(Errc::kUnsupportedType, state.error);
}

std::string formatModuleLoadError() {
  LoadState& state = loadState();
  const std::lock_guard lock(state.mutex);
  return state.error;
}

std::unique_ptr<Importer> makeDeferredVdbImporter() {
  return std::make_unique<DeferredImporter>("vdb", &FormatModule::makeVdbImporter);
}

std::unique_ptr<Importer> makeDeferredImageStackImporter() {
  return std::make_unique<DeferredImporter>("image-stack", &FormatModule::makeImageStackImporter);
}

}  // namespace volstream::brickstore
