#include <volstream/codec/codec.h>

#include <algorithm>

#include <volstream/codec/check.h>
#include <volstream/codec/errc.h>

namespace volstream::codec {

std::unique_ptr<Codec> Codec::trained(const TrainingSample&) const {
  throw CodecError(Errc::kBadParameter, std::string(id()) + ": this codec is not trainable");
}

std::string BrickShape::toString() const {
  return std::to_string(nx) + "x" + std::to_string(ny) + "x" + std::to_string(nz) + " " +
         std::string(codec::toString(type));
}

void CodecRegistry::add(Entry entry) {
  VS_CHECK(find(entry.id) == nullptr);
  VS_CHECK(findNumeric(entry.numericId) == nullptr);
  entry.decoder = entry.factory({});
  VS_CHECK(entry.decoder != nullptr);
  entries_.push_back(std::move(entry));
}

const CodecRegistry::Entry* CodecRegistry::find(std::string_view id) const {
  for (const Entry& e : entries_)
    if (e.id == id) return &e;
  return nullptr;
}

const CodecRegistry::Entry* CodecRegistry::findNumeric(std::uint8_t numericId) const {
  for (const Entry& e : entries_)
    if (e.numericId == numericId) return &e;
  return nullptr;
}

std::vector<std::string> CodecRegistry::ids() const {
  std::vector<std::string> out;
  for (const Entry& e : entries_) out.push_back(e.id);
  return out;
}

std::unique_ptr<Codec> CodecRegistry::create(std::string_view id, const CodecParams& params) const {
  const Entry* e = find(id);
  if (!e) {
    std::string known;
    for (const Entry& x : entries_) known += (known.empty() ? "" : ", ") + x.id;
    throw CodecError(Errc::kUnknownCodec,
                     "unknown codec '" + std::string(id) + "' (known: " + known + ")");
  }
  return e->factory(params);
}

std::unique_ptr<Codec> CodecRegistry::createFromState(std::uint8_t numericId,
                                                      std::span<const std::byte> state) const {
  const Entry* e = findNumeric(numericId);
  if (!e)
    throw CodecError(Errc::kUnknownCodec,
                     "no codec with numeric id " + std::to_string(numericId) + " is registered");
  if (!e->stateful())
    throw CodecError(Errc::kBadCodecState,
                     "codec " + e->id + " (id " + std::to_string(numericId) + ") has no state");
  std::unique_ptr<Codec> codec = e->stateFactory(state);
  VS_CHECK(codec != nullptr);
  return codec;
}

}  // namespace volstream::codec
