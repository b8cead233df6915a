// Client -> server messages: parseClientMessage and encode (PROTOCOL.md
// "Client -> server messages"). Validation order, which decides the code when
// a message has several problems: size, UTF-8, JSON, "type", "id", unknown
// fields, then each field in the order of the spec's table, then the checks
// across fields (bad_camera, bad_tf).
#include <algorithm>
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
using detail::ObjectReader;
using detail::OrderedJson;
using detail::quote;

// Indexed by ClientBody::index().
constexpr std::array<std::string_view, std::variant_size_v<ClientBody>> kClientTypes{
    "hello", "list",    "open",   "close", "camera", "tf",
    "mode",  "quality", "resize", "slice", "ack",    "stats"};

constexpr std::int64_t kMaxId = std::numeric_limits<std::uint32_t>::max();
constexpr std::size_t kMaxProtocolEntries = 16;
constexpr int kMinTfResolution = 2;
constexpr int kMaxTfResolution = 4096;

// Why `name` is not a valid dataset name, or empty when it is.
std::string datasetNameProblem(std::string_view name, const Limits& limits) {
  if (name.empty()) return "it is empty";
  if (name.size() > limits.maxDatasetNameBytes) {
    return "it has " + std::to_string(name.size()) + " bytes, over the limit of " +
           std::to_string(limits.maxDatasetNameBytes);
  }
  if (name.front() == '.') return "it starts with '.'";
  for (std::size_t i = 0; i < name.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(name[i]);
    const bool ok = (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-';
    if (!ok) {
      char hex[8];
      std::snprintf(hex, sizeof hex, "0x%02X", unsigned(c));
      return "byte " + std::to_string(i) + " (" + hex + ") is not in [A-Za-z0-9._-]";
    }
  }
  return {};
}

Hello readHello(const ObjectReader& r, const Limits& limits) {
  r.rejectUnknown({"type", "id", "protocol", "token", "client"});
  Hello h;
  const Json& list = r.require("protocol");
  const std::string expected = "an array of 1.." + std::to_string(kMaxProtocolEntries) +
                               " versions (integers in [0, " + std::to_string(kMaxId) + "])";
  if (!list.is_array() || list.empty() || list.size() > kMaxProtocolEntries) {
    r.badField("protocol", list, expected);
  }
  h.protocols.clear();
  for (std::size_t i = 0; i < list.size(); ++i) {
    h.protocols.push_back(
        std::uint32_t(r.integer("protocol[" + std::to_string(i) + "]", list[i], 0, kMaxId)));
  }
  h.token = r.optString("token", limits.maxTokenBytes).value_or("");
  h.client = r.optString("client", limits.maxClientNameBytes).value_or("");
  return h;
}

Open readOpen(const ObjectReader& r, const Limits& limits) {
  r.rejectUnknown({"type", "id", "dataset"});
  const Json& v = r.require("dataset");
  if (!v.is_string()) r.badField("dataset", v, "a dataset name (a string)");
  Open o{v.get<std::string>()};
  if (std::string why = datasetNameProblem(o.dataset, limits); !why.empty()) {
    r.context().fail(Errc::kBadName, "dataset name " + quote(o.dataset) + " is invalid: " + why);
  }
  return o;
}

TfMsg readTf(const ObjectReader& r, const Limits& limits) {
  r.rejectUnknown({"type", "id", "preset", "points", "domain", "resolution"});
  TfMsg tf;
  const Json* preset = r.find("preset");
  const Json* points = r.find("points");
  if (preset && points) {
    r.context().fail(Errc::kBadField, "give exactly one of \"preset\" or \"points\", not both");
  }
  if (!preset && !points) {
    r.context().fail(Errc::kMissingField, "missing field \"points\" (or \"preset\")");
  }
  if (preset) {
    const std::string expected = "a preset name (1.." + std::to_string(limits.maxDatasetNameBytes) +
                                 " bytes of [A-Za-z0-9._-], not starting with '.')";
    if (!preset->is_string()) r.badField("preset", *preset, expected);
    tf.preset = preset->get<std::string>();
    if (!datasetNameProblem(tf.preset, limits).empty()) r.badField("preset", *preset, expected);
    for (const char* only : {"domain", "resolution"}) {
      if (r.find(only)) {
        r.context().fail(Errc::kBadField,
                         "field " + quote(only) + " is only valid with \"points\", not \"preset\"");
      }
    }
    return tf;
  }
  const std::string countText = "an array of 1.." + std::to_string(limits.maxTfPoints) +
                                " points {\"x\": [0, 1], \"rgba\": [r, g, b, a] in [0, 1]}";
  if (!points->is_array()) r.badField("points", *points, countText);
  // No points is a transfer function the renderer cannot use, not a typing
  // error: bad_tf (PROTOCOL.md error table).
  if (points->empty()) r.context().fail(Errc::kBadTf, "the transfer function has no points");
  if (points->size() > limits.maxTfPoints) {
    r.context().fail(Errc::kBadField, "field \"points\" has " + std::to_string(points->size()) +
                                          " points, over the limit of " +
                                          std::to_string(limits.maxTfPoints));
  }
  tf.points.reserve(points->size());
  for (std::size_t i = 0; i < points->size(); ++i) {
    const std::string name = "points[" + std::to_string(i) + "]";
    const Json& p = (*points)[i];
    if (!p.is_object()) r.badField(name, p, "an object {\"x\": [0, 1], \"rgba\": [r, g, b, a]}");
    const ObjectReader pr(p, r.context(), name + ".");
    pr.rejectUnknown({"x", "rgba"});
    TfPointMsg point;
    point.x = pr.numberIn("x", 0, 1);
    const Json& rgba = pr.require("rgba");
    constexpr std::string_view kRgba = "an array of 4 numbers in [0, 1]";
    if (!rgba.is_array() || rgba.size() != 4) pr.badField("rgba", rgba, kRgba);
    for (std::size_t c = 0; c < 4; ++c) {
      const Json& v = rgba[c];
      if (!v.is_number() || !(v.get<double>() >= 0 && v.get<double>() <= 1)) {
        pr.badField("rgba[" + std::to_string(c) + "]", v, "a number in [0, 1]");
      }
      point.rgba[c] = v.get<double>();
    }
    if (!tf.points.empty() && point.x < tf.points.back().x) {
      r.context().fail(Errc::kBadTf, "points must be sorted by non-decreasing x: " + name +
                                         ".x = " + detail::formatNumber(point.x) +
                                         " is less than points[" + std::to_string(i - 1) +
                                         "].x = " + detail::formatNumber(tf.points.back().x));
    }
    tf.points.push_back(point);
  }
  if (const Json* d = r.find("domain")) {
    constexpr std::string_view kDomain = "[lo, hi] with finite lo < hi";
    if (!d->is_array() || d->size() != 2 || !(*d)[0].is_number() || !(*d)[1].is_number()) {
      r.badField("domain", *d, kDomain);
    }
    const double lo = (*d)[0].get<double>(), hi = (*d)[1].get<double>();
    if (!std::isfinite(lo) || !std::isfinite(hi) || !(lo < hi) || !std::isfinite(hi - lo)) {
      r.badField("domain", *d, kDomain);
    }
    tf.domain = std::array<double, 2>{lo, hi};
  }
  tf.resolution = int(r.optInteger("resolution", kMinTfResolution, kMaxTfResolution).value_or(256));
  return tf;
}

ModeMsg readMode(const ObjectReader& r) {
  r.rejectUnknown({"type", "id", "mode", "iso", "shading"});
  ModeMsg m;
  const Json& v = r.require("mode");
  constexpr std::string_view kModes = "\"dvr\", \"mip\" or \"iso\"";
  if (!v.is_string()) r.badField("mode", v, kModes);
  const auto& s = v.get_ref<const std::string&>();
  if (s == "dvr") {
    m.mode = Mode::kDvr;
  } else if (s == "mip") {
    m.mode = Mode::kMip;
  } else if (s == "iso") {
    m.mode = Mode::kIso;
  } else {
    r.badField("mode", v, kModes);
  }
  if (const Json* iso = r.find("iso")) m.iso = r.number("iso", *iso);
  m.shading = r.optBool("shading");
  return m;
}

QualityMsg readQuality(const ObjectReader& r) {
  r.rejectUnknown({"type", "id", "lod_tolerance", "step", "ert", "jpeg_quality",
                   "interaction_quality", "interaction_scale", "interaction_lod", "still_ms",
                   "lossless", "interaction_budget_ms", "accumulate", "preintegration"});
  constexpr double kInf = std::numeric_limits<double>::infinity();
  QualityMsg q;
  q.lodTolerance = r.optNumberIn("lod_tolerance", 0, kInf);
  q.step = r.optNumberIn("step", 0.05, 4);
  q.ert = r.optNumberIn("ert", 0, 1, /*loOpen=*/true);
  if (auto v = r.optInteger("jpeg_quality", 1, 100)) q.jpegQuality = int(*v);
  if (auto v = r.optInteger("interaction_quality", 1, 100)) q.interactionQuality = int(*v);
  q.interactionScale = r.optNumberIn("interaction_scale", 0.125, 1);
  q.interactionLod = r.optNumberIn("interaction_lod", 1, kInf);
  if (auto v = r.optInteger("still_ms", 0, 10000)) q.stillMs = int(*v);
  q.lossless = r.optBool("lossless");
  if (auto v = r.optInteger("interaction_budget_ms", 0, 10000)) q.interactionBudgetMs = int(*v);
  if (auto v = r.optInteger("accumulate", 1, 64)) q.accumulate = int(*v);
  q.preintegration = r.optBool("preintegration");
  return q;
}

ViewKind readView(const ObjectReader& r, const Json& v, std::string_view expected) {
  if (!v.is_string()) r.badField("view", v, expected);
  const auto view = parseViewKind(v.get_ref<const std::string&>());
  if (!view) r.badField("view", v, expected);
  return *view;
}

ResizeMsg readResize(const ObjectReader& r, const Limits& limits) {
  r.rejectUnknown({"type", "id", "view", "width", "height"});
  ResizeMsg m;
  if (const Json* v = r.find("view")) {
    m.view = readView(r, *v, "\"3d\", \"axial\", \"coronal\" or \"sagittal\"");
  }
  m.width = int(r.integer("width", r.require("width"), limits.minImageEdge, limits.maxImageEdge));
  m.height =
      int(r.integer("height", r.require("height"), limits.minImageEdge, limits.maxImageEdge));
  return m;
}

SliceMsg readSlice(const ObjectReader& r) {
  r.rejectUnknown({"type", "id", "view", "enabled", "position"});
  SliceMsg m;
  constexpr std::string_view kSliceViews = "\"axial\", \"coronal\" or \"sagittal\"";
  const Json& v = r.require("view");
  m.view = readView(r, v, kSliceViews);
  if (m.view == ViewKind::k3d) r.badField("view", v, kSliceViews);
  m.enabled = r.optBool("enabled").value_or(true);
  m.position = r.optNumberIn("position", 0, 1).value_or(0.5);
  return m;
}

ClientBody readBody(std::string_view type, const ObjectReader& r, const Limits& limits) {
  if (type == "hello") return readHello(r, limits);
  if (type == "list") return r.rejectUnknown({"type", "id"}), ClientBody{ListDatasets{}};
  if (type == "open") return readOpen(r, limits);
  if (type == "close") return r.rejectUnknown({"type", "id"}), ClientBody{CloseDataset{}};
  if (type == "camera") {
    r.rejectUnknown(
        {"type", "id", "view", "eye", "target", "up", "projection", "fov_y_deg", "ortho_height"});
    return detail::readCamera(r);
  }
  if (type == "tf") return readTf(r, limits);
  if (type == "mode") return readMode(r);
  if (type == "quality") return readQuality(r);
  if (type == "resize") return readResize(r, limits);
  if (type == "slice") return readSlice(r);
  if (type == "ack") {
    r.rejectUnknown({"type", "id", "frame"});
    return Ack{std::uint32_t(r.integer("frame", r.require("frame"), 0, kMaxId))};
  }
  r.rejectUnknown({"type", "id"});
  return StatsRequest{};
}

template <class... F>
struct Overloaded : F... {
  using F::operator()...;
};
template <class... F>
Overloaded(F...) -> Overloaded<F...>;

std::string viewName(ViewKind v) {
  return std::string(toString(v));
}

}  // namespace

bool isValidDatasetName(std::string_view name, const Limits& limits) {
  return datasetNameProblem(name, limits).empty();
}

std::string_view messageType(const ClientBody& body) {
  return kClientTypes[body.index()];
}

ClientMessage parseClientMessage(std::string_view text, const Limits& limits) {
  const Json doc = detail::parseTopLevelObject(text, limits.maxMessageBytes);
  Context ctx;
  // The id is read first so that every later error, unknown_type included,
  // carries it; an unreadable id is reported after the type.
  const Json* idValue = nullptr;
  if (auto it = doc.find("id"); it != doc.end()) {
    idValue = &*it;
    if (it->is_number_unsigned() && it->get<std::uint64_t>() <= std::uint64_t(kMaxId)) {
      ctx.id = std::uint32_t(it->get<std::uint64_t>());
    }
  }
  std::string accepted;
  for (std::string_view t : kClientTypes)
    accepted += (accepted.empty() ? "" : ", ") + std::string(t);
  const auto typeIt = doc.find("type");
  if (typeIt == doc.end())
    ctx.fail(Errc::kUnknownType, "missing \"type\" (accepted: " + accepted + ")");
  if (!typeIt->is_string()) {
    ctx.fail(Errc::kUnknownType, "\"type\" must be a string, got " + detail::describe(*typeIt));
  }
  const auto& type = typeIt->get_ref<const std::string&>();
  if (std::find(kClientTypes.begin(), kClientTypes.end(), type) == kClientTypes.end()) {
    ctx.fail(Errc::kUnknownType,
             "unknown message type " + quote(type) + " (accepted: " + accepted + ")");
  }
  ctx.what = type;
  const ObjectReader reader(doc, ctx);
  if (idValue && !ctx.id) {
    reader.badField("id", *idValue, "an integer in [0, " + std::to_string(kMaxId) + "]");
  }
  return ClientMessage{ctx.id, readBody(type, reader, limits)};
}

std::string encode(const ClientMessage& message) {
  OrderedJson j = OrderedJson::object();
  j["type"] = messageType(message.body);
  if (message.id) j["id"] = *message.id;
  std::visit(Overloaded{
                 [&](const Hello& h) {
                   j["protocol"] = h.protocols;
                   if (!h.token.empty()) j["token"] = h.token;
                   if (!h.client.empty()) j["client"] = h.client;
                 },
                 [&](const ListDatasets&) {},
                 [&](const Open& o) { j["dataset"] = o.dataset; },
                 [&](const CloseDataset&) {},
                 [&](const CameraMsg& c) { detail::writeCamera(c, j); },
                 [&](const TfMsg& tf) {
                   if (!tf.preset.empty()) {
                     j["preset"] = tf.preset;
                   } else {
                     OrderedJson points = OrderedJson::array();
                     for (const TfPointMsg& p : tf.points) {
                       points.push_back({{"x", p.x}, {"rgba", p.rgba}});
                     }
                     j["points"] = std::move(points);
                   }
                   if (tf.domain) j["domain"] = *tf.domain;
                   if (tf.preset.empty() || tf.resolution != 256) j["resolution"] = tf.resolution;
                 },
                 [&](const ModeMsg& m) {
                   j["mode"] = toString(m.mode);
                   if (m.iso) j["iso"] = *m.iso;
                   if (m.shading) j["shading"] = *m.shading;
                 },
                 [&](const QualityMsg& q) {
                   if (q.lodTolerance) j["lod_tolerance"] = *q.lodTolerance;
                   if (q.step) j["step"] = *q.step;
                   if (q.ert) j["ert"] = *q.ert;
                   if (q.jpegQuality) j["jpeg_quality"] = *q.jpegQuality;
                   if (q.interactionQuality) j["interaction_quality"] = *q.interactionQuality;
                   if (q.interactionScale) j["interaction_scale"] = *q.interactionScale;
                   if (q.interactionLod) j["interaction_lod"] = *q.interactionLod;
                   if (q.stillMs) j["still_ms"] = *q.stillMs;
                   if (q.lossless) j["lossless"] = *q.lossless;
                   if (q.interactionBudgetMs) j["interaction_budget_ms"] = *q.interactionBudgetMs;
                   if (q.accumulate) j["accumulate"] = *q.accumulate;
                   if (q.preintegration) j["preintegration"] = *q.preintegration;
                 },
                 [&](const ResizeMsg& m) {
                   j["view"] = viewName(m.view);
                   j["width"] = m.width;
                   j["height"] = m.height;
                 },
                 [&](const SliceMsg& m) {
                   j["view"] = viewName(m.view);
                   j["enabled"] = m.enabled;
                   j["position"] = m.position;
                 },
                 [&](const Ack& a) { j["frame"] = a.frame; },
                 [&](const StatsRequest&) {},
             },
             message.body);
  return j.dump(-1, ' ', /*ensure_ascii=*/false, OrderedJson::error_handler_t::replace);
}

}  // namespace volstream::protocol
