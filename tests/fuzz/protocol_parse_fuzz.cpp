// Property: on arbitrary bytes, parseClientMessage, parseServerMessage and
// decodeFrame either return or throw ProtocolError — never crash, leak, hang
// or hit undefined behaviour — and everything they accept re-encodes
// faithfully: a client or server message M accepted from the input satisfies
// parse(encode(M)) == M (memberwise equality, the defaulted operator== of the
// message structs; parsed numbers are finite, so == is exact) and
// encode(parse(encode(M))) == encode(M); an accepted frame whose header_bytes
// is 64 re-encodes (encodeFrame of its header and payload) to the same bytes.
//
// Input: the whole buffer is tried as each of the three (a text message and a
// frame share no prefix, so no selector byte is needed).
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <volstream/protocol/messages.h>

namespace {

using namespace volstream::protocol;

[[noreturn]] void propertyFailed(const char* what, const std::string& detail) {
  std::fprintf(stderr, "protocol_parse_fuzz: %s: %s\n", what, detail.c_str());
  std::abort();
}

void checkClient(std::string_view text) {
  ClientMessage m;
  try {
    m = parseClientMessage(text);
  } catch (const ProtocolError&) {
    return;
  }
  const std::string once = encode(m);
  ClientMessage back;
  try {
    back = parseClientMessage(once);
  } catch (const ProtocolError& e) {
    propertyFailed("client re-encoding rejected", once + " -> " + e.what());
  }
  if (!(back == m)) propertyFailed("client round trip changed the message", once);
  if (encode(back) != once) propertyFailed("client encoding unstable", once);
}

void checkServer(std::string_view text) {
  ServerMessage m;
  try {
    m = parseServerMessage(text);
  } catch (const ProtocolError&) {
    return;
  }
  const std::string once = encode(m);
  ServerMessage back;
  try {
    back = parseServerMessage(once);
  } catch (const ProtocolError& e) {
    propertyFailed("server re-encoding rejected", once + " -> " + e.what());
  }
  if (!(back == m)) propertyFailed("server round trip changed the message", once);
  if (encode(back) != once) propertyFailed("server encoding unstable", once);
}

void checkFrame(std::span<const std::uint8_t> bytes) {
  FrameHeader h;
  std::size_t offset = 0;
  try {
    h = decodeFrame(bytes, &offset);
  } catch (const ProtocolError&) {
    return;
  }
  if (offset < kFrameHeaderBytes || offset > bytes.size()) {
    propertyFailed("payload offset outside the message", std::to_string(offset));
  }
  if (offset != kFrameHeaderBytes) return;  // a later version's longer header
  const std::vector<std::uint8_t> again = encodeFrame(h, bytes.subspan(offset));
  if (!std::equal(again.begin(), again.end(), bytes.begin(), bytes.end())) {
    propertyFailed("frame re-encoding differs", toString(h));
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  checkClient(text);
  checkServer(text);
  checkFrame(std::span<const std::uint8_t>(data, size));
  return 0;
}
