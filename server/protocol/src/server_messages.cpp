// Server -> client messages: encode (server) and parseServerMessage (clients).
// A client ignores unknown fields (PROTOCOL.md "Conventions"), but every known
// field must be present and of the right type: a client cannot act on a
// `welcome` without limits or a `dataset` without dims.
#include <array>
#include <cmath>
#include <limits>
#include <string>
#include <utility>

#include "camera_fields.h"
#include "json_support.h"

namespace volstream::protocol {
namespace {

using detail::Context;
using detail::Json;
using detail::kAnyLength;
using detail::ObjectReader;
using detail::OrderedJson;

// Indexed by ServerBody::index().
constexpr std::array<std::string_view, std::variant_size_v<ServerBody>> kServerTypes{
    "welcome", "datasets", "opened", "closed", "stats", "error", "bye"};

constexpr std::int64_t kMaxU32 = std::numeric_limits<std::uint32_t>::max();
constexpr std::int64_t kMaxInt = std::numeric_limits<int>::max();
constexpr std::size_t kMaxHistogramBins = 65536;

const Json& requireObject(const ObjectReader& r, std::string_view field) {
  const Json& v = r.require(field);
  if (!v.is_object()) r.badField(field, v, "an object");
  return v;
}

template <std::size_t N>
std::array<double, N> readNumbers(const ObjectReader& r, std::string_view field) {
  const Json& v = r.require(field);
  const std::string expected = "an array of " + std::to_string(N) + " finite numbers";
  if (!v.is_array() || v.size() != N) r.badField(field, v, expected);
  std::array<double, N> out{};
  for (std::size_t i = 0; i < N; ++i) {
    if (!v[i].is_number() || !std::isfinite(v[i].get<double>())) r.badField(field, v, expected);
    out[i] = v[i].get<double>();
  }
  return out;
}

int readInt(const ObjectReader& r, std::string_view field) {
  return int(r.integer(field, r.require(field), 0, kMaxInt));
}

DatasetInfo readDataset(const ObjectReader& r) {
  DatasetInfo d;
  d.name = r.requireString("name", kAnyLength);
  const Json& dims = r.require("dims");
  if (!dims.is_array() || dims.size() != 3) {
    r.badField("dims", dims, "an array of 3 non-negative integers");
  }
  for (std::size_t i = 0; i < 3; ++i) d.dims[i] = r.unsignedInteger("dims", dims[i]);
  d.type = r.requireString("type", kAnyLength);
  d.spacing = readNumbers<3>(r, "spacing");
  d.valueRange = readNumbers<2>(r, "value_range");
  d.levels = readInt(r, "levels");
  d.brickSize = readInt(r, "brick_size");
  const ObjectReader h(requireObject(r, "histogram"), r.context(), r.name("histogram."));
  d.histogram.range = readNumbers<2>(h, "range");
  const Json& counts = h.require("counts");
  if (!counts.is_array() || counts.size() > kMaxHistogramBins) {
    h.badField("counts", counts, "an array of non-negative integers");
  }
  d.histogram.counts.reserve(counts.size());
  for (const Json& c : counts) d.histogram.counts.push_back(h.unsignedInteger("counts", c));
  d.histogram.level = readInt(h, "level");
  return d;
}

OrderedJson writeDataset(const DatasetInfo& d) {
  return {{"name", d.name},
          {"dims", d.dims},
          {"type", d.type},
          {"spacing", d.spacing},
          {"value_range", d.valueRange},
          {"levels", d.levels},
          {"brick_size", d.brickSize},
          {"histogram",
           {{"range", d.histogram.range},
            {"counts", d.histogram.counts},
            {"level", d.histogram.level}}}};
}

// An ObjectReader for a nested object whose field names are prefixed "name.".
ObjectReader nested(const ObjectReader& r, std::string_view field) {
  return ObjectReader(requireObject(r, field), r.context(), r.name(field) + ".");
}

ServerBody readBody(std::string_view type, const ObjectReader& r) {
  if (type == "welcome") {
    Welcome w;
    w.protocol = std::uint32_t(r.integer("protocol", r.require("protocol"), 0, kMaxU32));
    w.server = r.requireString("server", kAnyLength);
    w.session = std::uint32_t(r.integer("session", r.require("session"), 0, kMaxU32));
    const ObjectReader l = nested(r, "limits");
    w.limits.maxMessageBytes = l.requireUnsigned("max_message_bytes");
    w.limits.maxImageEdge = readInt(l, "max_image_edge");
    w.limits.maxTfPoints = l.requireUnsigned("max_tf_points");
    w.limits.maxFramesInFlight = readInt(l, "max_frames_in_flight");
    return w;
  }
  if (type == "datasets") {
    Datasets ds;
    const Json& list = r.require("datasets");
    if (!list.is_array()) r.badField("datasets", list, "an array of dataset objects");
    for (std::size_t i = 0; i < list.size(); ++i) {
      const std::string name = "datasets[" + std::to_string(i) + "]";
      if (!list[i].is_object()) r.badField(name, list[i], "a dataset object");
      ds.datasets.push_back(readDataset(ObjectReader(list[i], r.context(), name + ".")));
    }
    return ds;
  }
  if (type == "opened") {
    Opened o;
    o.dataset = readDataset(nested(r, "dataset"));
    o.camera = detail::readCamera(nested(r, "camera"));
    o.tf = r.requireString("tf", kAnyLength);
    const Json& presets = r.require("presets");
    if (!presets.is_array()) r.badField("presets", presets, "an array of strings");
    for (const Json& p : presets) o.presets.push_back(r.string("presets", p, kAnyLength));
    return o;
  }
  if (type == "closed") return Closed{};
  if (type == "stats") {
    StatsReply s;
    const ObjectReader session = nested(r, "session");
    s.framesSent = session.requireUnsigned("frames_sent");
    s.bytesSent = session.requireUnsigned("bytes_sent");
    s.framesDropped = session.requireUnsigned("frames_dropped");
    s.framesInFlight = readInt(session, "frames_in_flight");
    const ObjectReader server = nested(r, "server");
    s.sessions = server.requireUnsigned("sessions");
    s.framesRendered = server.requireUnsigned("frames_rendered");
    s.renderQueue = server.requireUnsigned("render_queue");
    const ObjectReader cache = nested(r, "cache");
    s.slots = cache.requireUnsigned("slots");
    s.resident = cache.requireUnsigned("resident");
    s.hits = cache.requireUnsigned("hits");
    s.misses = cache.requireUnsigned("misses");
    s.uploads = cache.requireUnsigned("uploads");
    s.evictions = cache.requireUnsigned("evictions");
    s.atlasBytes = cache.requireUnsigned("atlas_bytes");
    s.cpuHits = cache.requireUnsigned("cpu_hits");
    s.cpuMisses = cache.requireUnsigned("cpu_misses");
    s.cpuResidentBytes = cache.requireUnsigned("cpu_resident_bytes");
    return s;
  }
  if (type == "error") {
    ErrorMsg e;
    const Json& code = r.require("code");
    const auto parsed =
        code.is_string() ? parseErrc(code.get_ref<const std::string&>()) : std::optional<Errc>();
    if (!parsed) r.badField("code", code, "an error code of PROTOCOL.md");
    e.code = *parsed;
    e.message = r.requireString("message", kAnyLength);
    return e;
  }
  Bye b;
  b.reason = r.requireString("reason", kAnyLength);
  return b;
}

template <class... F>
struct Overloaded : F... {
  using F::operator()...;
};
template <class... F>
Overloaded(F...) -> Overloaded<F...>;

}  // namespace

std::string_view messageType(const ServerBody& body) {
  return kServerTypes[body.index()];
}

ServerMessage parseServerMessage(std::string_view text, const Limits& limits) {
  const Json doc = detail::parseTopLevelObject(text, limits.maxServerMessageBytes);
  Context ctx;
  const Json* idValue = nullptr;
  if (auto it = doc.find("id"); it != doc.end()) {
    idValue = &*it;
    if (it->is_number_unsigned() && it->get<std::uint64_t>() <= std::uint64_t(kMaxU32)) {
      ctx.id = std::uint32_t(it->get<std::uint64_t>());
    }
  }
  const auto typeIt = doc.find("type");
  if (typeIt == doc.end() || !typeIt->is_string()) {
    ctx.fail(Errc::kUnknownType, "server message without a string \"type\"");
  }
  const auto& type = typeIt->get_ref<const std::string&>();
  bool known = false;
  for (std::string_view t : kServerTypes) known = known || t == type;
  if (!known) ctx.fail(Errc::kUnknownType, "unknown server message type " + detail::quote(type));
  ctx.what = type;
  const ObjectReader reader(doc, ctx);
  if (idValue && !ctx.id) reader.badField("id", *idValue, "an integer in [0, 4294967295]");
  return ServerMessage{ctx.id, readBody(type, reader)};
}

std::string encode(const ServerMessage& message) {
  OrderedJson j = OrderedJson::object();
  j["type"] = messageType(message.body);
  if (message.id) j["id"] = *message.id;
  std::visit(Overloaded{
                 [&](const Welcome& w) {
                   j["protocol"] = w.protocol;
                   j["server"] = w.server;
                   j["session"] = w.session;
                   j["limits"] = {{"max_message_bytes", w.limits.maxMessageBytes},
                                  {"max_image_edge", w.limits.maxImageEdge},
                                  {"max_tf_points", w.limits.maxTfPoints},
                                  {"max_frames_in_flight", w.limits.maxFramesInFlight}};
                 },
                 [&](const Datasets& ds) {
                   OrderedJson list = OrderedJson::array();
                   for (const DatasetInfo& d : ds.datasets) list.push_back(writeDataset(d));
                   j["datasets"] = std::move(list);
                 },
                 [&](const Opened& o) {
                   j["dataset"] = writeDataset(o.dataset);
                   OrderedJson camera = OrderedJson::object();
                   detail::writeCamera(o.camera, camera);
                   j["camera"] = std::move(camera);
                   j["tf"] = o.tf;
                   j["presets"] = o.presets;
                 },
                 [&](const Closed&) {},
                 [&](const StatsReply& s) {
                   j["session"] = {{"frames_sent", s.framesSent},
                                   {"bytes_sent", s.bytesSent},
                                   {"frames_dropped", s.framesDropped},
                                   {"frames_in_flight", s.framesInFlight}};
                   j["server"] = {{"sessions", s.sessions},
                                  {"frames_rendered", s.framesRendered},
                                  {"render_queue", s.renderQueue}};
                   j["cache"] = {{"slots", s.slots},
                                 {"resident", s.resident},
                                 {"hits", s.hits},
                                 {"misses", s.misses},
                                 {"uploads", s.uploads},
                                 {"evictions", s.evictions},
                                 {"atlas_bytes", s.atlasBytes},
                                 {"cpu_hits", s.cpuHits},
                                 {"cpu_misses", s.cpuMisses},
                                 {"cpu_resident_bytes", s.cpuResidentBytes}};
                 },
                 [&](const ErrorMsg& e) {
                   j["code"] = toString(e.code);
                   j["message"] = e.message;
                 },
                 [&](const Bye& b) { j["reason"] = b.reason; },
             },
             message.body);
  return j.dump(-1, ' ', /*ensure_ascii=*/false, OrderedJson::error_handler_t::replace);
}

}  // namespace volstream::protocol
