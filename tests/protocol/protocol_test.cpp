// server/protocol: every message round-trips; every malformed input gets its
// specific error code (PROTOCOL.md "Error codes"); frame headers round-trip
// and every rejection a reader must make is made.
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <volstream/protocol/messages.h>

namespace volstream::protocol {
// Readable failures: "bad_name" instead of 13.
void PrintTo(Errc code, std::ostream* os) {
  *os << toString(code);
}
}  // namespace volstream::protocol

namespace {

using namespace volstream::protocol;
using ::testing::HasSubstr;
using ::testing::Not;

// The error parseClientMessage throws for `text`; fails the test if it accepts.
ProtocolError clientError(std::string_view text, const Limits& limits = {}) {
  try {
    parseClientMessage(text, limits);
  } catch (const ProtocolError& e) {
    EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << e.what();
    return e;
  }
  ADD_FAILURE() << "accepted: " << text;
  return ProtocolError(Errc::kInternal, "accepted");
}

ProtocolError serverError(std::string_view text) {
  try {
    parseServerMessage(text);
  } catch (const ProtocolError& e) {
    return e;
  }
  ADD_FAILURE() << "accepted: " << text;
  return ProtocolError(Errc::kInternal, "accepted");
}

#define EXPECT_CLIENT_ERROR(text, errc, mentions)                \
  do {                                                           \
    const ProtocolError e_ = clientError(text);                  \
    EXPECT_EQ(e_.code(), errc) << (text) << " -> " << e_.what(); \
    EXPECT_THAT(e_.what(), HasSubstr(mentions)) << (text);       \
  } while (0)

std::string camera(std::string_view fields) {
  return std::string(R"({"type":"camera","id":7,)") + std::string(fields) + "}";
}

std::vector<ClientMessage> sampleClientMessages() {
  std::vector<ClientMessage> all;
  all.push_back({1, Hello{{1, 2}, "s3cr\xC3\xA9t", "volstream-client 0.1"}});
  all.push_back({std::nullopt, Hello{}});
  all.push_back({2, ListDatasets{}});
  all.push_back({3, Open{"shepp-logan_64.v2"}});
  all.push_back({4, CloseDataset{}});
  CameraMsg cam;
  cam.eye = {1.5, -2.25, 1e-3};
  cam.target = {0.1, 0.2, 0.3};
  cam.up = {0, 1, 0};
  cam.fovYDeg = 33.3;
  all.push_back({5, cam});
  cam.orthographic = true;
  cam.orthoHeight = 2.5;
  all.push_back({4294967295u, cam});
  all.push_back({6, TfMsg{"bone", {}, std::nullopt, 256}});
  TfMsg points;
  points.points = {
      {0, {0, 0, 0, 0}}, {0.25, {1, 0.5, 0.125, 0.1}}, {0.25, {1, 1, 1, 1}}, {1, {0, 1, 0, 1}}};
  points.domain = std::array<double, 2>{-1000, 3000.5};
  points.resolution = 1024;
  all.push_back({7, points});
  all.push_back({8, ModeMsg{Mode::kIso, 0.3, true}});
  all.push_back({9, ModeMsg{Mode::kMip, std::nullopt, std::nullopt}});
  all.push_back({10, QualityMsg{}});
  all.push_back({11, QualityMsg{0.5, 1.0, 0.99, 90, 50, 0.25, 8, 0, false, 25, 4, true}});
  all.push_back({12, ResizeMsg{ViewKind::k3d, 1920, 1080}});
  all.push_back({13, ResizeMsg{ViewKind::kSagittal, 16, 4096}});
  all.push_back({14, SliceMsg{ViewKind::kCoronal, false, 0.125}});
  all.push_back({15, Ack{123456}});
  all.push_back({0, StatsRequest{}});
  return all;
}

DatasetInfo sampleDataset(std::string name) {
  DatasetInfo d;
  d.name = std::move(name);
  d.dims = {512, 256, 7};
  d.type = "i16";
  d.spacing = {0.5, 0.5, 2.25};
  d.valueRange = {-1024, 3071};
  d.levels = 5;
  d.brickSize = 32;
  d.histogram.range = {-1024, 3071};
  d.histogram.counts.assign(256, 0);
  for (std::size_t i = 0; i < 256; ++i) d.histogram.counts[i] = i * i * 1000003ull;
  d.histogram.level = 1;
  return d;
}

std::vector<ServerMessage> sampleServerMessages() {
  std::vector<ServerMessage> all;
  all.push_back({1, Welcome{1, "volstream 0.1.0", 42, ServerLimits{65536, 2048, 1024, 2}}});
  all.push_back({2, Datasets{{sampleDataset("a"), sampleDataset("b.c")}}});
  all.push_back({std::nullopt, Datasets{}});
  CameraMsg cam;
  cam.eye = {100, 200, 300};
  cam.target = {32, 32, 32};
  all.push_back({3, Opened{sampleDataset("ct"), cam, "bone", {"bone", "cloud", "grayscale"}}});
  all.push_back({4, Closed{}});
  StatsReply s;
  s.framesSent = 10, s.bytesSent = 1ull << 40, s.framesDropped = 3, s.framesInFlight = 2;
  s.sessions = 4, s.framesRendered = 99, s.renderQueue = 1;
  s.slots = 512, s.resident = 300, s.hits = 1000, s.misses = 20, s.uploads = 20, s.evictions = 0;
  s.atlasBytes = 1ull << 30, s.cpuHits = 5, s.cpuMisses = 6, s.cpuResidentBytes = 7;
  all.push_back({5, s});
  all.push_back({6, ErrorMsg{Errc::kBadName, "dataset name \"../x\" is invalid"}});
  all.push_back({std::nullopt, ErrorMsg{Errc::kInternal, "render failed: GL_OUT_OF_MEMORY"}});
  all.push_back({std::nullopt, Bye{"shutdown"}});
  return all;
}

// ---- round trips -----------------------------------------------------------

TEST(ProtocolRoundTrip, EveryClientMessageRoundTripsThroughItsText) {
  for (const ClientMessage& m : sampleClientMessages()) {
    const std::string text = encode(m);
    SCOPED_TRACE(text);
    EXPECT_EQ(parseClientMessage(text), m);
  }
}

TEST(ProtocolRoundTrip, EveryClientMessageTypeIsCovered) {
  std::vector<bool> seen(std::variant_size_v<ClientBody>, false);
  for (const ClientMessage& m : sampleClientMessages()) seen[m.body.index()] = true;
  for (std::size_t i = 0; i < seen.size(); ++i) EXPECT_TRUE(seen[i]) << i;
}

TEST(ProtocolRoundTrip, EveryServerMessageRoundTripsThroughItsText) {
  std::vector<bool> seen(std::variant_size_v<ServerBody>, false);
  for (const ServerMessage& m : sampleServerMessages()) {
    const std::string text = encode(m);
    SCOPED_TRACE(text);
    EXPECT_EQ(parseServerMessage(text), m);
    seen[m.body.index()] = true;
  }
  for (std::size_t i = 0; i < seen.size(); ++i) EXPECT_TRUE(seen[i]) << i;
}

TEST(ProtocolRoundTrip, EncodingIsDeterministicAndStable) {
  for (const ClientMessage& m : sampleClientMessages()) {
    const std::string text = encode(m);
    EXPECT_EQ(encode(m), text);
    EXPECT_EQ(encode(parseClientMessage(text)), text);
  }
  for (const ServerMessage& m : sampleServerMessages()) {
    EXPECT_EQ(encode(parseServerMessage(encode(m))), encode(m));
  }
}

TEST(ProtocolRoundTrip, EncodedMessagesStartWithTheirType) {
  EXPECT_THAT(encode(ClientMessage{3, Ack{9}}), HasSubstr(R"({"type":"ack","id":3,"frame":9})"));
  EXPECT_EQ(encode(ServerMessage{std::nullopt, Closed{}}), R"({"type":"closed"})");
}

TEST(ProtocolRoundTrip, MessageTypesAreTheWireSpellings) {
  EXPECT_EQ(messageType(ClientBody{CameraMsg{}}), "camera");
  EXPECT_EQ(messageType(ClientBody{StatsRequest{}}), "stats");
  EXPECT_EQ(messageType(ServerBody{StatsReply{}}), "stats");
  EXPECT_EQ(messageType(ServerBody{ErrorMsg{}}), "error");
}

TEST(ProtocolParser, AppliesDefaultsForOptionalFields) {
  const ClientMessage m =
      parseClientMessage(R"({"type":"camera","eye":[0,0,5],"target":[0,0,0],"up":[0,1,0]})");
  const auto& c = std::get<CameraMsg>(m.body);
  EXPECT_FALSE(m.id.has_value());
  EXPECT_EQ(c.view, ViewKind::k3d);
  EXPECT_FALSE(c.orthographic);
  EXPECT_EQ(c.fovYDeg, 40);
  EXPECT_EQ(c.orthoHeight, 1);
  const auto s = std::get<SliceMsg>(parseClientMessage(R"({"type":"slice","view":"axial"})").body);
  EXPECT_TRUE(s.enabled);
  EXPECT_EQ(s.position, 0.5);
  const auto tf = std::get<TfMsg>(
      parseClientMessage(R"({"type":"tf","points":[{"x":0,"rgba":[0,0,0,0]}]})").body);
  EXPECT_EQ(tf.resolution, 256);
  EXPECT_FALSE(tf.domain.has_value());
  const auto r =
      std::get<ResizeMsg>(parseClientMessage(R"({"type":"resize","width":16,"height":16})").body);
  EXPECT_EQ(r.view, ViewKind::k3d);
}

TEST(ProtocolParser, AcceptsIntegersForNumberFieldsAndValidMultibyteUtf8) {
  const auto m = parseClientMessage(
      "{\"type\":\"hello\",\"protocol\":[1],\"client\":\"caf\xC3\xA9 \xE2\x82\xAC "
      "\xF0\x9F\x98\x80\"}");
  EXPECT_EQ(std::get<Hello>(m.body).client, "caf\xC3\xA9 \xE2\x82\xAC \xF0\x9F\x98\x80");
  const auto q =
      std::get<QualityMsg>(parseClientMessage(R"({"type":"quality","step":1,"ert":1})").body);
  EXPECT_EQ(q.step, 1.0);
  EXPECT_EQ(q.ert, 1.0);
}

// ---- size, UTF-8, JSON -----------------------------------------------------

TEST(ProtocolParser, RejectsMessageOverTheSizeLimitBeforeAnythingElse) {
  std::string text = R"({"type":"list","client":")" + std::string(70000, 'a') + "\xFF\"}";
  EXPECT_EQ(clientError(text).code(), Errc::kTooLarge);
  EXPECT_THAT(clientError(text).what(), HasSubstr("65536"));
}

TEST(ProtocolParser, AcceptsMessageOfExactlyTheSizeLimit) {
  Limits limits;
  std::string text = R"({"type":"list"})";
  limits.maxMessageBytes = text.size();
  EXPECT_NO_THROW(parseClientMessage(text, limits));
  limits.maxMessageBytes = text.size() - 1;
  EXPECT_EQ(clientError(text, limits).code(), Errc::kTooLarge);
}

TEST(ProtocolParser, RejectsOverlongUtf8) {
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xC0\xAF\"}", Errc::kBadUtf8, "byte 20");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xE0\x80\xAF\"}", Errc::kBadUtf8, "0xE0");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xF0\x80\x80\xAF\"}", Errc::kBadUtf8, "0xF0");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xC1\xBF\"}", Errc::kBadUtf8, "0xC1");
}

TEST(ProtocolParser, RejectsUtf8EncodedSurrogates) {
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xED\xA0\x80\"}", Errc::kBadUtf8, "0xED");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xED\xBF\xBF\"}", Errc::kBadUtf8, "0xED");
}

TEST(ProtocolParser, RejectsCodePointsAboveU10FFFF) {
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xF4\x90\x80\x80\"}", Errc::kBadUtf8, "0xF4");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xF5\x80\x80\x80\"}", Errc::kBadUtf8, "0xF5");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xFF\"}", Errc::kBadUtf8, "0xFF");
}

TEST(ProtocolParser, RejectsTruncatedAndStrayUtf8Sequences) {
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\xE2\x82\"}", Errc::kBadUtf8, "0xE2");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\x80\"}", Errc::kBadUtf8, "0x80");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\"}\xC3", Errc::kBadUtf8, "byte 15");
}

TEST(ProtocolParser, ValidatesUtf8PerUnicodeTable37) {
  EXPECT_TRUE(isValidUtf8(""));
  EXPECT_TRUE(isValidUtf8("\x7F\xC2\x80\xDF\xBF\xE0\xA0\x80\xED\x9F\xBF\xEE\x80\x80"));
  EXPECT_TRUE(isValidUtf8("\xF0\x90\x80\x80\xF4\x8F\xBF\xBF"));
  EXPECT_TRUE(isValidUtf8(std::string_view("\0", 1)));
  EXPECT_FALSE(isValidUtf8("\xC2"));
  EXPECT_FALSE(isValidUtf8("\xE0\x9F\xBF"));
  EXPECT_FALSE(isValidUtf8("\xF0\x8F\xBF\xBF"));
  EXPECT_FALSE(isValidUtf8("\xC2\xC0"));
  EXPECT_FALSE(isValidUtf8("\xF4\x80\x80"));
}

TEST(ProtocolParser, RejectsUnparseableJson) {
  EXPECT_CLIENT_ERROR("", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\"", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{'type':'list'}", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\"} {}", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",}", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":NaN}", Errc::kBadJson, "JSON");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\",\"x\":\"\\ud800\"}", Errc::kBadJson, "surrogate");
  EXPECT_CLIENT_ERROR("{\"type\":\"list\"} // comment", Errc::kBadJson, "JSON");
}

TEST(ProtocolParser, RejectsTopLevelValueThatIsNotAnObject) {
  EXPECT_CLIENT_ERROR("[]", Errc::kBadJson, "array");
  EXPECT_CLIENT_ERROR("\"list\"", Errc::kBadJson, "string");
  EXPECT_CLIENT_ERROR("null", Errc::kBadJson, "null");
}

TEST(ProtocolParser, RejectsDuplicateKeys) {
  EXPECT_CLIENT_ERROR(R"({"type":"list","type":"stats"})", Errc::kBadJson,
                      "duplicate key \"type\"");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"x":0,"x":1,"rgba":[0,0,0,0]}]})", Errc::kBadJson,
                      "duplicate");
}

TEST(ProtocolParser, RejectsNestingDeeperThanThirtyTwo) {
  std::string deep = R"({"type":"list","x":)" + std::string(40, '[') + std::string(40, ']') + "}";
  EXPECT_CLIENT_ERROR(deep, Errc::kBadJson, "nested deeper than 32");
  // A hostile message of only brackets fails fast, without deep recursion.
  EXPECT_CLIENT_ERROR(std::string(60000, '['), Errc::kBadJson, "nested");
}

// ---- type and id -----------------------------------------------------------

TEST(ProtocolParser, RejectsMessageWithoutType) {
  EXPECT_CLIENT_ERROR(R"({"id":3})", Errc::kUnknownType, "missing \"type\"");
}

TEST(ProtocolParser, RejectsTypeThatIsNotAString) {
  EXPECT_CLIENT_ERROR(R"({"type":7})", Errc::kUnknownType, "must be a string");
}

TEST(ProtocolParser, RejectsUnknownTypeAndListsTheAcceptedOnes) {
  const ProtocolError e = clientError(R"({"type":"cmaera","id":12})");
  EXPECT_EQ(e.code(), Errc::kUnknownType);
  EXPECT_THAT(e.what(), HasSubstr("\"cmaera\""));
  EXPECT_THAT(e.what(), HasSubstr("camera"));
  EXPECT_EQ(e.id(), std::optional<std::uint32_t>(12));
}

TEST(ProtocolParser, RejectsIdOutOfRange) {
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":4294967296})", Errc::kBadField, "\"id\"");
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":-1})", Errc::kBadField, "[0, 4294967295]");
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":1.5})", Errc::kBadField, "\"id\"");
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":"1"})", Errc::kBadField, "\"id\"");
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":18446744073709551616})", Errc::kBadField, "\"id\"");
  EXPECT_FALSE(clientError(R"({"type":"list","id":-1})").id().has_value());
}

TEST(ProtocolParser, RequiresIdsWithoutFractionOrExponent) {
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":1.0})", Errc::kBadField, "\"id\"");
  EXPECT_CLIENT_ERROR(R"({"type":"list","id":1e2})", Errc::kBadField, "\"id\"");
  EXPECT_EQ(parseClientMessage(R"({"type":"list","id":4294967295})").id, 4294967295u);
  EXPECT_EQ(parseClientMessage(R"({"type":"list","id":0})").id, 0u);
}

TEST(ProtocolParser, AttachesTheIdToEveryLaterError) {
  EXPECT_EQ(clientError(camera(R"("eye":[1,1,1],"target":[1,1,1])")).id(), 7u);
  EXPECT_EQ(clientError(camera(R"("target":[1,1,1])")).id(), 7u);
  EXPECT_EQ(clientError(R"({"type":"open","id":99,"dataset":"../x"})").id(), 99u);
  EXPECT_EQ(clientError(R"({"type":"open","id":99,"bogus":1})").id(), 99u);
  EXPECT_FALSE(clientError(R"({"type":"open","dataset":"../x"})").id().has_value());
}

// ---- fields ----------------------------------------------------------------

TEST(ProtocolParser, RejectsUnknownFieldByName) {
  const ProtocolError e = clientError(camera(R"("eye":[0,0,5],"target":[0,0,0],"fov":30)"));
  EXPECT_EQ(e.code(), Errc::kBadField);
  EXPECT_THAT(e.what(), HasSubstr("unknown field \"fov\""));
  EXPECT_THAT(e.what(), HasSubstr("fov_y_deg"));
  EXPECT_CLIENT_ERROR(R"({"type":"list","verbose":true})", Errc::kBadField, "\"verbose\"");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"x":0,"rgba":[0,0,0,0],"alpha":1}]})",
                      Errc::kBadField, "points[0].alpha");
}

TEST(ProtocolParser, RejectsMissingRequiredFieldsByName) {
  EXPECT_CLIENT_ERROR(camera(R"("target":[0,0,0])"), Errc::kMissingField, "\"eye\"");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,1])"), Errc::kMissingField, "\"target\"");
  EXPECT_CLIENT_ERROR(R"({"type":"open"})", Errc::kMissingField, "\"dataset\"");
  EXPECT_CLIENT_ERROR(R"({"type":"ack"})", Errc::kMissingField, "\"frame\"");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","token":"t"})", Errc::kMissingField, "\"protocol\"");
  EXPECT_CLIENT_ERROR(R"({"type":"mode","iso":3})", Errc::kMissingField, "\"mode\"");
  EXPECT_CLIENT_ERROR(R"({"type":"resize","width":64})", Errc::kMissingField, "\"height\"");
  EXPECT_CLIENT_ERROR(R"({"type":"slice","position":0.5})", Errc::kMissingField, "\"view\"");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"rgba":[0,0,0,0]}]})", Errc::kMissingField,
                      "points[0].x");
}

TEST(ProtocolParser, RejectsFieldsOfTheWrongJsonType) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":5})", Errc::kBadField, "\"dataset\"");
  EXPECT_CLIENT_ERROR(R"({"type":"ack","frame":"5"})", Errc::kBadField, "\"frame\"");
  EXPECT_CLIENT_ERROR(R"({"type":"quality","lossless":1})", Errc::kBadField, "true or false");
  EXPECT_CLIENT_ERROR(R"({"type":"quality","step":"0.5"})", Errc::kBadField, "\"step\"");
  EXPECT_CLIENT_ERROR(R"({"type":"quality","jpeg_quality":85.5})", Errc::kBadField, "1, 100");
  EXPECT_CLIENT_ERROR(R"({"type":"mode","mode":"DVR"})", Errc::kBadField, "\"dvr\"");
  EXPECT_CLIENT_ERROR(R"({"type":"mode","mode":"dvr","shading":"yes"})", Errc::kBadField,
                      "shading");
  EXPECT_CLIENT_ERROR(R"({"type":"mode","mode":"iso","iso":null})", Errc::kBadField, "\"iso\"");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":1})", Errc::kBadField, "\"protocol\"");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[1],"token":7})", Errc::kBadField, "\"token\"");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0],"projection":"fisheye")"),
                      Errc::kBadField, "orthographic");
}

TEST(ProtocolParser, NamesFieldValueAndRangeInRangeErrors) {
  const ProtocolError e = clientError(R"({"type":"quality","step":9})");
  EXPECT_EQ(e.code(), Errc::kBadField);
  EXPECT_THAT(e.what(), HasSubstr("quality: field \"step\" must be a number in [0.05, 4], got 9"));
}

struct QualityCase {
  const char* json;
  const char* field;
};

TEST(ProtocolParser, RejectsEveryQualityFieldOutOfRange) {
  const QualityCase cases[] = {
      {R"("lod_tolerance":-0.1)", "lod_tolerance"},
      {R"("step":0.04)", "step"},
      {R"("step":4.01)", "step"},
      {R"("ert":0)", "ert"},
      {R"("ert":1.5)", "ert"},
      {R"("jpeg_quality":0)", "jpeg_quality"},
      {R"("jpeg_quality":101)", "jpeg_quality"},
      {R"("interaction_quality":0)", "interaction_quality"},
      {R"("interaction_scale":0.1)", "interaction_scale"},
      {R"("interaction_scale":2)", "interaction_scale"},
      {R"("interaction_lod":0.5)", "interaction_lod"},
      {R"("still_ms":-1)", "still_ms"},
      {R"("still_ms":10001)", "still_ms"},
      {R"("interaction_budget_ms":-5)", "interaction_budget_ms"},
      {R"("accumulate":0)", "accumulate"},
      {R"("accumulate":65)", "accumulate"},
      {R"("accumulate":2.5)", "accumulate"},
      {R"("preintegration":1)", "preintegration"},
      {R"("lod_tolerance":1e999)", "lod_tolerance"},
  };
  for (const QualityCase& c : cases) {
    EXPECT_CLIENT_ERROR(std::string(R"({"type":"quality",)") + c.json + "}", Errc::kBadField,
                        c.field);
  }
  EXPECT_NO_THROW(parseClientMessage(
      R"({"type":"quality","lod_tolerance":0,"step":0.05,"ert":1,"jpeg_quality":1,"interaction_quality":100,"interaction_scale":0.125,"interaction_lod":1,"still_ms":10000,"lossless":true,"accumulate":64,"preintegration":false})"));
  EXPECT_EQ(std::get<QualityMsg>(parseClientMessage(R"({"type":"quality"})").body), QualityMsg{});
}

// ---- dataset names ---------------------------------------------------------

TEST(ProtocolParser, RejectsDatasetNameWithParentDirectory) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"../x"})", Errc::kBadName, "\"../x\"");
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"a/../../x"})", Errc::kBadName, "0x2F");
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":".."})", Errc::kBadName, "starts with '.'");
}

TEST(ProtocolParser, RejectsAbsoluteDatasetPath) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"/etc/passwd"})", Errc::kBadName, "/etc/passwd");
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"C:\\x"})", Errc::kBadName, "0x3A");
}

TEST(ProtocolParser, RejectsEmptyDatasetName) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":""})", Errc::kBadName, "empty");
}

TEST(ProtocolParser, RejectsDatasetNameWithLeadingDot) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":".hidden"})", Errc::kBadName, "starts with '.'");
}

TEST(ProtocolParser, RejectsDatasetNameOverSixtyFourBytes) {
  const std::string name(65, 'a');
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":")" + name + "\"}", Errc::kBadName,
                      "65 bytes, over the limit of 64");
  EXPECT_NO_THROW(
      parseClientMessage(R"({"type":"open","dataset":")" + std::string(64, 'a') + "\"}"));
}

TEST(ProtocolParser, RejectsDatasetNameWithCharactersOutsideTheAllowedSet) {
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"a b"})", Errc::kBadName, "0x20");
  EXPECT_CLIENT_ERROR("{\"type\":\"open\",\"dataset\":\"caf\xC3\xA9\"}", Errc::kBadName, "0xC3");
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"a\u0000b"})", Errc::kBadName, "0x00");
  EXPECT_CLIENT_ERROR(R"({"type":"open","dataset":"a\nb"})", Errc::kBadName, "0x0A");
}

TEST(ProtocolParser, AcceptsDatasetNamesOfTheAllowedSet) {
  EXPECT_TRUE(isValidDatasetName("Shepp-Logan_64.v2"));
  EXPECT_TRUE(isValidDatasetName("a..b"));
  EXPECT_TRUE(isValidDatasetName("-"));
  EXPECT_FALSE(isValidDatasetName("."));
  EXPECT_FALSE(isValidDatasetName("a\\b"));
  Limits shortNames;
  shortNames.maxDatasetNameBytes = 3;
  EXPECT_FALSE(isValidDatasetName("abcd", shortNames));
}

// ---- camera ----------------------------------------------------------------

TEST(ProtocolParser, RejectsCameraWithInfiniteCoordinate) {
  // JSON has no Inf literal; 1e999 overflows binary64 and is reported by path.
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,1e999,5],"target":[0,0,0])"), Errc::kBadField, "eye[1]");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,-1e400])"), Errc::kBadField,
                      "target[2]");
}

TEST(ProtocolParser, RejectsCameraWithNaNWrittenAsString) {
  EXPECT_CLIENT_ERROR(camera(R"("eye":["NaN",0,5],"target":[0,0,0])"), Errc::kBadField, "\"eye\"");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0],"up":["Infinity",0,0])"),
                      Errc::kBadField, "\"up\"");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0],"fov_y_deg":"NaN")"),
                      Errc::kBadField, "fov_y_deg");
}

TEST(ProtocolParser, RejectsCameraVectorsOfTheWrongShape) {
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,5],"target":[0,0,0])"), Errc::kBadField, "3 finite");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5,1],"target":[0,0,0])"), Errc::kBadField, "3 finite");
  EXPECT_CLIENT_ERROR(camera(R"("eye":{"x":0},"target":[0,0,0])"), Errc::kBadField, "\"eye\"");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,1e31],"target":[0,0,0])"), Errc::kBadField, "1e+30");
}

TEST(ProtocolParser, RejectsCameraWithEyeEqualToTarget) {
  EXPECT_CLIENT_ERROR(camera(R"("eye":[1,2,3],"target":[1,2,3])"), Errc::kBadCamera,
                      "eye [1, 2, 3] equals target");
  // Closer than binary32 can tell apart at this magnitude.
  EXPECT_CLIENT_ERROR(camera(R"("eye":[1000,0,0],"target":[1000.0000001,0,0])"), Errc::kBadCamera,
                      "equals target");
  EXPECT_NO_THROW(parseClientMessage(camera(R"("eye":[1e-3,0,0],"target":[0,0,0])")));
}

TEST(ProtocolParser, RejectsCameraWithZeroOrParallelUp) {
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0],"up":[0,0,0])"), Errc::kBadCamera,
                      "is zero");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0])"), Errc::kBadCamera, "parallel");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[0,0,5],"target":[0,0,0],"up":[0,0,-3])"), Errc::kBadCamera,
                      "parallel");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[1,1,1],"target":[0,0,0],"up":[2,2,2])"), Errc::kBadCamera,
                      "parallel");
  EXPECT_NO_THROW(parseClientMessage(camera(R"("eye":[5,0,0],"target":[0,0,0])")));
}

TEST(ProtocolParser, RejectsCameraForAnyViewButThreeD) {
  EXPECT_CLIENT_ERROR(camera(R"("view":"axial","eye":[5,0,0],"target":[0,0,0])"), Errc::kBadField,
                      "\"3d\"");
  EXPECT_CLIENT_ERROR(camera(R"("view":"top","eye":[5,0,0],"target":[0,0,0])"), Errc::kBadField,
                      "\"view\"");
}

TEST(ProtocolParser, RejectsFieldOfViewAndOrthoHeightOutOfRange) {
  EXPECT_CLIENT_ERROR(camera(R"("eye":[5,0,0],"target":[0,0,0],"fov_y_deg":0)"), Errc::kBadField,
                      "(0, 180)");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[5,0,0],"target":[0,0,0],"fov_y_deg":180)"), Errc::kBadField,
                      "(0, 180)");
  EXPECT_CLIENT_ERROR(camera(R"("eye":[5,0,0],"target":[0,0,0],"ortho_height":0)"), Errc::kBadField,
                      "> 0");
}

// ---- transfer functions ----------------------------------------------------

TEST(ProtocolParser, RejectsTransferFunctionWithNoPoints) {
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[]})", Errc::kBadTf, "no points");
}

TEST(ProtocolParser, RejectsTransferFunctionWithNeitherPresetNorPoints) {
  EXPECT_CLIENT_ERROR(R"({"type":"tf","resolution":64})", Errc::kMissingField, "\"points\"");
}

TEST(ProtocolParser, RejectsUnsortedTransferFunction) {
  EXPECT_CLIENT_ERROR(
      R"({"type":"tf","points":[{"x":0.5,"rgba":[0,0,0,0]},{"x":0.25,"rgba":[1,1,1,1]}]})",
      Errc::kBadTf, "points[1].x = 0.25 is less than points[0].x = 0.5");
}

TEST(ProtocolParser, RejectsTransferFunctionWithPresetAndPoints) {
  EXPECT_CLIENT_ERROR(R"({"type":"tf","preset":"bone","points":[{"x":0,"rgba":[0,0,0,0]}]})",
                      Errc::kBadField, "not both");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","preset":"bone","domain":[0,1]})", Errc::kBadField,
                      "only valid with \"points\"");
}

TEST(ProtocolParser, RejectsInvalidPresetNames) {
  EXPECT_CLIENT_ERROR(R"({"type":"tf","preset":""})", Errc::kBadField, "\"preset\"");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","preset":"../bone"})", Errc::kBadField, "\"preset\"");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","preset":3})", Errc::kBadField, "\"preset\"");
}

TEST(ProtocolParser, RejectsTransferFunctionPointsOutOfRange) {
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"x":1.5,"rgba":[0,0,0,0]}]})", Errc::kBadField,
                      "points[0].x");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"x":0,"rgba":[0,0,2,0]}]})", Errc::kBadField,
                      "points[0].rgba[2]");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[{"x":0,"rgba":[0,0,0]}]})", Errc::kBadField,
                      "points[0].rgba");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[5]})", Errc::kBadField, "points[0]");
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":{"x":0}})", Errc::kBadField, "\"points\"");
}

TEST(ProtocolParser, RejectsTransferFunctionOverThePointLimit) {
  std::string points;
  for (int i = 0; i < 1025; ++i)
    points += std::string(i ? "," : "") + R"({"x":0,"rgba":[0,0,0,0]})";
  EXPECT_CLIENT_ERROR(R"({"type":"tf","points":[)" + points + "]}", Errc::kBadField,
                      "1025 points, over the limit of 1024");
}

TEST(ProtocolParser, RejectsBadDomainAndResolution) {
  const std::string p = R"({"type":"tf","points":[{"x":0,"rgba":[0,0,0,0]}],)";
  EXPECT_CLIENT_ERROR(p + R"("domain":[1,1]})", Errc::kBadField, "lo < hi");
  EXPECT_CLIENT_ERROR(p + R"("domain":[2,1]})", Errc::kBadField, "\"domain\"");
  EXPECT_CLIENT_ERROR(p + R"("domain":[-1e308,1e308]})", Errc::kBadField, "\"domain\"");
  EXPECT_CLIENT_ERROR(p + R"("domain":[0]})", Errc::kBadField, "\"domain\"");
  EXPECT_CLIENT_ERROR(p + R"("resolution":1})", Errc::kBadField, "[2, 4096]");
  EXPECT_CLIENT_ERROR(p + R"("resolution":4097})", Errc::kBadField, "[2, 4096]");
}

// ---- resize, slice, hello --------------------------------------------------

TEST(ProtocolParser, RejectsResizeOutsideTheImageEdgeLimits) {
  EXPECT_CLIENT_ERROR(R"({"type":"resize","width":15,"height":64})", Errc::kBadField, "[16, 4096]");
  EXPECT_CLIENT_ERROR(R"({"type":"resize","width":64,"height":4097})", Errc::kBadField,
                      "\"height\"");
  EXPECT_CLIENT_ERROR(R"({"type":"resize","width":64.5,"height":64})", Errc::kBadField,
                      "\"width\"");
  Limits serverLimits;
  serverLimits.maxImageEdge = 2048;
  EXPECT_EQ(clientError(R"({"type":"resize","width":2049,"height":64})", serverLimits).code(),
            Errc::kBadField);
  EXPECT_NO_THROW(
      parseClientMessage(R"({"type":"resize","width":2048,"height":16})", serverLimits));
}

TEST(ProtocolParser, RejectsSliceOfTheThreeDView) {
  EXPECT_CLIENT_ERROR(R"({"type":"slice","view":"3d"})", Errc::kBadField, "\"axial\"");
  EXPECT_CLIENT_ERROR(R"({"type":"slice","view":"axial","position":1.01})", Errc::kBadField,
                      "position");
}

TEST(ProtocolParser, RejectsHelloProtocolListsOutsideOneToSixteenEntries) {
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[]})", Errc::kBadField, "1..16");
  std::string seventeen = "1";
  for (int i = 0; i < 16; ++i) seventeen += ",1";
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[)" + seventeen + "]}", Errc::kBadField,
                      "1..16");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[1,-2]})", Errc::kBadField, "protocol[1]");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[1.5]})", Errc::kBadField, "protocol[0]");
  const std::string sixteen = seventeen.substr(2);
  EXPECT_EQ(
      std::get<Hello>(parseClientMessage(R"({"type":"hello","protocol":[)" + sixteen + "]}").body)
          .protocols.size(),
      16u);
}

TEST(ProtocolParser, RejectsHelloTokenAndClientNameOverTheirLimits) {
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[1],"token":")" + std::string(257, 't') + "\"}",
                      Errc::kBadField, "at most 256 bytes");
  EXPECT_CLIENT_ERROR(R"({"type":"hello","protocol":[1],"client":")" + std::string(65, 'c') + "\"}",
                      Errc::kBadField, "at most 64 bytes");
  EXPECT_NO_THROW(parseClientMessage(R"({"type":"hello","protocol":[1],"token":")" +
                                     std::string(256, 't') + "\"}"));
}

TEST(ProtocolParser, KeepsErrorMessagesOnOneLineWhateverTheInput) {
  const char* inputs[] = {
      "{\"type\":\"open\",\"dataset\":\"a\\nb\\r\\u2028\"}",
      "{\"type\":\"x\\ny\"}",
      "{\"type\":\"list\",\"a\\nb\":1}",
      "{\"type\":\"quality\",\"step\":\"\\n\\n\"}",
      "{\"type\":\n\"list\"\n,\n}",
      "{\"type\":\"tf\",\"preset\":\"\\n\"}",
  };
  for (const char* text : inputs) {
    const ProtocolError e = clientError(text);
    EXPECT_THAT(e.what(), Not(HasSubstr("\n"))) << text;
    EXPECT_THAT(e.what(), Not(HasSubstr("\r"))) << text;
  }
}

TEST(ProtocolParser, ReportsAcceptedValuesForUnknownTypes) {
  EXPECT_THAT(
      clientError(R"({"type":"zoom"})").what(),
      HasSubstr("hello, list, open, close, camera, tf, mode, quality, resize, slice, ack, stats"));
}

// ---- error codes -----------------------------------------------------------

TEST(ProtocolErrc, EveryCodeHasADistinctWireSpellingThatParsesBack) {
  std::vector<std::string> seen;
  for (int i = 1; i <= int(Errc::kBadFrame); ++i) {
    const Errc code = Errc(i);
    const std::string wire(toString(code));
    EXPECT_EQ(parseErrc(wire), code) << wire;
    EXPECT_EQ(std::count(seen.begin(), seen.end(), wire), 0) << wire;
    seen.push_back(wire);
    EXPECT_NE(std::error_code(code).message(), "unknown volstream.protocol error");
  }
  EXPECT_EQ(toString(Errc::kBadName), "bad_name");
  EXPECT_EQ(toString(Errc::kUnsupportedVersion), "unsupported_version");
  EXPECT_FALSE(parseErrc("no_such_code").has_value());
  EXPECT_STREQ(errorCategory().name(), "volstream.protocol");
  const std::error_code ec = Errc::kBadTf;
  EXPECT_EQ(&ec.category(), &errorCategory());
}

// ---- server messages (clients parse them) ----------------------------------

TEST(ServerMessageParser, IgnoresUnknownFields) {
  const ServerMessage m = parseServerMessage(
      R"({"type":"bye","reason":"idle","since":"2030","extra":{"nested":[1,2]}})");
  EXPECT_EQ(std::get<Bye>(m.body).reason, "idle");
}

TEST(ServerMessageParser, RejectsMissingAndMistypedFields) {
  EXPECT_EQ(serverError(R"({"type":"welcome","protocol":1,"server":"x","session":1})").code(),
            Errc::kMissingField);
  EXPECT_THAT(
      serverError(
          R"({"type":"welcome","protocol":1,"server":"x","session":1,"limits":{"max_message_bytes":1,"max_image_edge":1,"max_tf_points":1}})")
          .what(),
      HasSubstr("limits.max_frames_in_flight"));
  EXPECT_EQ(serverError(R"({"type":"bye","reason":5})").code(), Errc::kBadField);
  EXPECT_EQ(serverError(R"({"type":"error","code":"bogus","message":"x"})").code(),
            Errc::kBadField);
  EXPECT_EQ(serverError(R"({"type":"datasets","datasets":[{"name":"a"}]})").code(),
            Errc::kMissingField);
}

TEST(ServerMessageParser, RejectsUnknownTypesAndNonObjects) {
  EXPECT_EQ(serverError(R"({"type":"hello","protocol":[1]})").code(), Errc::kUnknownType);
  EXPECT_EQ(serverError(R"([1,2])").code(), Errc::kBadJson);
  EXPECT_EQ(serverError("\xC0\x80").code(), Errc::kBadUtf8);
}

TEST(ServerMessageParser, KeepsTheIdOfAnError) {
  const ServerMessage m = parseServerMessage(
      R"({"type":"error","id":17,"code":"bad_camera","message":"eye equals target"})");
  EXPECT_EQ(m.id, 17u);
  EXPECT_EQ(std::get<ErrorMsg>(m.body).code, Errc::kBadCamera);
}

TEST(ServerMessageParser, AcceptsMessagesLargerThanTheClientMessageLimit) {
  Datasets many;
  for (int i = 0; i < 100; ++i) many.datasets.push_back(sampleDataset("d" + std::to_string(i)));
  const std::string text = encode(ServerMessage{1, many});
  ASSERT_GT(text.size(), Limits{}.maxMessageBytes);
  EXPECT_EQ(std::get<Datasets>(parseServerMessage(text).body).datasets.size(), 100u);
}

// ---- frames ----------------------------------------------------------------

FrameHeader sampleHeader() {
  FrameHeader h;
  h.frameId = 0x01020304;
  h.requestId = 0xA0B0C0D0;
  h.width = 1920;
  h.height = 1080;
  h.encoding = Encoding::kPng;
  h.kind = FrameKind::kFinal;
  h.view = ViewKind::kSagittal;
  h.complete = true;
  h.lossless = true;
  h.completeness = 0.75f;
  h.maxError = 3.5f;
  h.renderMs = 12.25f;
  h.encodeMs = 4.5f;
  h.serverMs = 20.125f;
  h.cacheHitRate = 0.5f;
  h.finestLevel = 0;
  h.coarsestLevel = 3;
  h.bricksDrawn = 777;
  return h;
}

std::vector<std::uint8_t> sampleFrame() {
  const std::vector<std::uint8_t> payload{0x89, 'P', 'N', 'G', 1, 2, 3};
  return encodeFrame(sampleHeader(), payload);
}

FrameHeader decodeOrFail(const std::vector<std::uint8_t>& bytes, std::size_t* offset = nullptr) {
  return decodeFrame(std::span<const std::uint8_t>(bytes), offset);
}

std::string frameError(const std::vector<std::uint8_t>& bytes) {
  try {
    decodeOrFail(bytes);
  } catch (const ProtocolError& e) {
    EXPECT_EQ(e.code(), Errc::kBadFrame);
    return e.what();
  }
  ADD_FAILURE() << "frame accepted";
  return {};
}

TEST(FrameHeaderCodec, RoundTripsEveryField) {
  const std::vector<std::uint8_t> bytes = sampleFrame();
  ASSERT_EQ(bytes.size(), kFrameHeaderBytes + 7);
  std::size_t offset = 0;
  FrameHeader expected = sampleHeader();
  expected.payloadBytes = 7;
  EXPECT_EQ(decodeOrFail(bytes, &offset), expected);
  EXPECT_EQ(offset, kFrameHeaderBytes);
  EXPECT_EQ(bytes[kFrameHeaderBytes], 0x89);
}

TEST(FrameHeaderCodec, WritesLittleEndianFieldsAtTheSpecifiedOffsets) {
  const std::vector<std::uint8_t> b = sampleFrame();
  const std::uint8_t head[] = {'V',  'S',  'F',  'R',  64,   0,    1,    0,
                               0x04, 0x03, 0x02, 0x01, 0xD0, 0xC0, 0xB0, 0xA0,
                               0x80, 0x07, 0x38, 0x04, 2,    2,    3,    3};
  for (std::size_t i = 0; i < sizeof head; ++i) EXPECT_EQ(b[i], head[i]) << "offset " << i;
  auto f32At = [&](std::size_t at) {
    std::uint32_t u =
        b[at] | (b[at + 1] << 8) | (b[at + 2] << 16) | (std::uint32_t(b[at + 3]) << 24);
    float f;
    std::memcpy(&f, &u, 4);
    return f;
  };
  EXPECT_EQ(f32At(24), 0.75f);
  EXPECT_EQ(f32At(28), 3.5f);
  EXPECT_EQ(f32At(32), 12.25f);
  EXPECT_EQ(f32At(36), 4.5f);
  EXPECT_EQ(f32At(40), 20.125f);
  EXPECT_EQ(f32At(44), 0.5f);
  EXPECT_EQ(b[48], 0);
  EXPECT_EQ(b[50], 3);
  EXPECT_EQ(b[52] | (b[53] << 8), 777);
  EXPECT_EQ(b[56], 7);
  for (std::size_t i = 60; i < 64; ++i) EXPECT_EQ(b[i], 0);
}

TEST(FrameHeaderCodec, KeepsNaNMaxErrorAndNoLevelMarkers) {
  FrameHeader h;
  h.maxError = std::numeric_limits<float>::quiet_NaN();
  const std::vector<std::uint8_t> bytes = encodeFrame(h, {});
  const FrameHeader back = decodeOrFail(bytes);
  EXPECT_TRUE(std::isnan(back.maxError));
  EXPECT_EQ(back.finestLevel, 0xFFFF);
  EXPECT_EQ(back.coarsestLevel, 0xFFFF);
  EXPECT_EQ(back.payloadBytes, 0u);
}

TEST(FrameHeaderCodec, EncodingIsDeterministic) {
  EXPECT_EQ(sampleFrame(), sampleFrame());
  std::array<std::uint8_t, kFrameHeaderBytes> a{}, b{};
  encodeFrameHeader(sampleHeader(), a);
  b.fill(0xEE);
  encodeFrameHeader(sampleHeader(), b);
  EXPECT_EQ(a, b);
}

TEST(FrameHeaderCodec, UsesHeaderBytesForThePayloadOffset) {
  std::vector<std::uint8_t> b = sampleFrame();
  b.insert(b.begin() + kFrameHeaderBytes, 8, 0xAB);  // a later version's extra fields
  b[4] = 72;
  std::size_t offset = 0;
  EXPECT_EQ(decodeOrFail(b, &offset).payloadBytes, 7u);
  EXPECT_EQ(offset, 72u);
}

TEST(FrameHeaderCodec, RejectsMessagesShorterThanTheHeader) {
  std::vector<std::uint8_t> b = sampleFrame();
  b.resize(63);
  EXPECT_THAT(frameError(b), HasSubstr("63 bytes"));
  EXPECT_THAT(frameError({}), HasSubstr("0 bytes"));
}

TEST(FrameHeaderCodec, RejectsWrongMagic) {
  std::vector<std::uint8_t> b = sampleFrame();
  b[3] = 'X';
  EXPECT_THAT(frameError(b), HasSubstr("magic"));
}

TEST(FrameHeaderCodec, RejectsHeaderBytesBelowSixtyFourOrBeyondTheMessage) {
  std::vector<std::uint8_t> b = sampleFrame();
  b[4] = 63;
  EXPECT_THAT(frameError(b), HasSubstr("header_bytes 63"));
  b[4] = 0, b[5] = 1;  // 256 > 71 bytes
  EXPECT_THAT(frameError(b), HasSubstr("header_bytes 256"));
}

TEST(FrameHeaderCodec, RejectsAnotherVersion) {
  std::vector<std::uint8_t> b = sampleFrame();
  b[6] = 2;
  EXPECT_THAT(frameError(b), HasSubstr("version 2"));
  b[6] = 0;
  EXPECT_THAT(frameError(b), HasSubstr("version 0"));
}

TEST(FrameHeaderCodec, RejectsUnknownEncodingKindAndView) {
  for (std::uint8_t e : {0, 3, 255}) {
    std::vector<std::uint8_t> b = sampleFrame();
    b[20] = e;
    EXPECT_THAT(frameError(b), HasSubstr("encoding"));
  }
  std::vector<std::uint8_t> b = sampleFrame();
  b[21] = 3;
  EXPECT_THAT(frameError(b), HasSubstr("kind 3"));
  b = sampleFrame();
  b[22] = 4;
  EXPECT_THAT(frameError(b), HasSubstr("view 4"));
}

TEST(FrameHeaderCodec, RejectsReservedFlagBitsAndReservedField) {
  for (int bit = 2; bit < 8; ++bit) {
    std::vector<std::uint8_t> b = sampleFrame();
    b[23] |= std::uint8_t(1u << bit);
    EXPECT_THAT(frameError(b), HasSubstr("reserved flag bits"));
  }
  std::vector<std::uint8_t> b = sampleFrame();
  b[63] = 1;
  EXPECT_THAT(frameError(b), HasSubstr("reserved field"));
}

TEST(FrameHeaderCodec, RejectsPayloadBytesThatDisagreeWithTheLength) {
  std::vector<std::uint8_t> b = sampleFrame();
  b.push_back(0);
  EXPECT_THAT(frameError(b), HasSubstr("payload_bytes 7 disagrees with the 8 bytes"));
  b = sampleFrame();
  b.pop_back();
  EXPECT_THAT(frameError(b), HasSubstr("payload_bytes 7"));
  b = sampleFrame();
  b[59] = 0x80;
  EXPECT_THAT(frameError(b), HasSubstr("disagrees"));
}

TEST(FrameHeaderCodec, DescribesAFrameOnOneLine) {
  FrameHeader h = sampleHeader();
  h.payloadBytes = 7;
  const std::string s = toString(h);
  EXPECT_THAT(s, HasSubstr("frame 16909060 req 2695938256 final sagittal 1920x1080 png 7 B"));
  EXPECT_EQ(s.find('\n'), std::string::npos);
}

}  // namespace
