// Property: parsePhantomSpec (the built-in importer's "header": the
// phantom:KIND:XxYxZ[:TYPE] spec) never crashes or hangs on any text; it
// returns nullopt (not a phantom spec), throws brickstore::Error, or returns a
// spec that prints back to a string which parses to the same spec.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/codec/check.h>

namespace bs = volstream::brickstore;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  std::optional<bs::PhantomSpec> spec;
  try {
    spec = bs::parsePhantomSpec(text);
  } catch (const bs::Error&) {
    return 0;
  }
  if (!spec) return 0;
  const auto again = bs::parsePhantomSpec(spec->toString());  // must not throw
  VS_CHECK(again.has_value());
  VS_CHECK(again->kind == spec->kind && again->dims == spec->dims && again->type == spec->type);
  return 0;
}
