// The binary frame header (PROTOCOL.md "Server -> client frames"): written and
// read byte by byte as little-endian, whatever the host's byte order.
#include <bit>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include <volstream/protocol/messages.h>

namespace volstream::protocol {
namespace {

constexpr std::uint8_t kMagic[4] = {'V', 'S', 'F', 'R'};
constexpr std::uint8_t kFlagComplete = 1u << 0;
constexpr std::uint8_t kFlagLossless = 1u << 1;
constexpr std::uint8_t kReservedFlags = 0xFC;

void put16(std::uint8_t* p, std::uint16_t v) {
  p[0] = std::uint8_t(v);
  p[1] = std::uint8_t(v >> 8);
}
void put32(std::uint8_t* p, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = std::uint8_t(v >> (8 * i));
}
void putF32(std::uint8_t* p, float v) {
  put32(p, std::bit_cast<std::uint32_t>(v));
}
std::uint16_t get16(const std::uint8_t* p) {
  return std::uint16_t(p[0] | (p[1] << 8));
}
std::uint32_t get32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) |
         (std::uint32_t(p[3]) << 24);
}
float getF32(const std::uint8_t* p) {
  return std::bit_cast<float>(get32(p));
}

[[noreturn]] void reject(const std::string& why) {
  throw ProtocolError(Errc::kBadFrame, "bad frame: " + why);
}

std::string hex(unsigned v) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%02X", v);
  return buf;
}

std::string num(float v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", double(v));
  return buf;
}

}  // namespace

void encodeFrameHeader(const FrameHeader& h, std::span<std::uint8_t, kFrameHeaderBytes> out) {
  std::uint8_t* p = out.data();
  for (int i = 0; i < 4; ++i) p[i] = kMagic[i];
  put16(p + 4, std::uint16_t(kFrameHeaderBytes));
  put16(p + 6, std::uint16_t(kVersion));
  put32(p + 8, h.frameId);
  put32(p + 12, h.requestId);
  put16(p + 16, h.width);
  put16(p + 18, h.height);
  p[20] = std::uint8_t(h.encoding);
  p[21] = std::uint8_t(h.kind);
  p[22] = std::uint8_t(h.view);
  p[23] = std::uint8_t((h.complete ? kFlagComplete : 0) | (h.lossless ? kFlagLossless : 0));
  putF32(p + 24, h.completeness);
  putF32(p + 28, h.maxError);
  putF32(p + 32, h.renderMs);
  putF32(p + 36, h.encodeMs);
  putF32(p + 40, h.serverMs);
  putF32(p + 44, h.cacheHitRate);
  put16(p + 48, h.finestLevel);
  put16(p + 50, h.coarsestLevel);
  put32(p + 52, h.bricksDrawn);
  put32(p + 56, h.payloadBytes);
  put32(p + 60, 0);
}

std::vector<std::uint8_t> encodeFrame(FrameHeader header, std::span<const std::uint8_t> payload) {
  if (payload.size() > std::numeric_limits<std::uint32_t>::max()) {
    throw ProtocolError(Errc::kInternal, "frame payload of " + std::to_string(payload.size()) +
                                             " bytes does not fit the u32 payload_bytes field");
  }
  header.payloadBytes = std::uint32_t(payload.size());
  std::vector<std::uint8_t> out(kFrameHeaderBytes + payload.size());
  encodeFrameHeader(header,
                    std::span<std::uint8_t, kFrameHeaderBytes>(out.data(), kFrameHeaderBytes));
  if (!payload.empty()) std::copy(payload.begin(), payload.end(), out.begin() + kFrameHeaderBytes);
  return out;
}

FrameHeader decodeFrame(std::span<const std::uint8_t> message, std::size_t* payloadOffset) {
  const std::size_t n = message.size();
  if (n < kFrameHeaderBytes) {
    reject("message of " + std::to_string(n) + " bytes is shorter than the " +
           std::to_string(kFrameHeaderBytes) + "-byte header");
  }
  const std::uint8_t* p = message.data();
  for (int i = 0; i < 4; ++i) {
    if (p[i] != kMagic[i]) {
      reject("magic " + hex(p[0]) + " " + hex(p[1]) + " " + hex(p[2]) + " " + hex(p[3]) +
             " is not \"VSFR\"");
    }
  }
  const std::size_t headerBytes = get16(p + 4);
  if (headerBytes < kFrameHeaderBytes || headerBytes > n) {
    reject("header_bytes " + std::to_string(headerBytes) + " is not in [64, message length " +
           std::to_string(n) + "]");
  }
  if (const unsigned version = get16(p + 6); version != kVersion) {
    reject("version " + std::to_string(version) + " is not " + std::to_string(kVersion));
  }
  FrameHeader h;
  h.frameId = get32(p + 8);
  h.requestId = get32(p + 12);
  h.width = get16(p + 16);
  h.height = get16(p + 18);
  if (p[20] != std::uint8_t(Encoding::kJpeg) && p[20] != std::uint8_t(Encoding::kPng)) {
    reject("unknown encoding " + std::to_string(p[20]) + " (1 JPEG, 2 PNG)");
  }
  h.encoding = Encoding(p[20]);
  if (p[21] > std::uint8_t(FrameKind::kFinal)) {
    reject("unknown kind " + std::to_string(p[21]) + " (0..2)");
  }
  h.kind = FrameKind(p[21]);
  if (p[22] >= kViewCount) reject("unknown view " + std::to_string(p[22]) + " (0..3)");
  h.view = ViewKind(p[22]);
  if (p[23] & kReservedFlags) reject("reserved flag bits set: flags " + hex(p[23]));
  h.complete = (p[23] & kFlagComplete) != 0;
  h.lossless = (p[23] & kFlagLossless) != 0;
  h.completeness = getF32(p + 24);
  h.maxError = getF32(p + 28);
  h.renderMs = getF32(p + 32);
  h.encodeMs = getF32(p + 36);
  h.serverMs = getF32(p + 40);
  h.cacheHitRate = getF32(p + 44);
  h.finestLevel = get16(p + 48);
  h.coarsestLevel = get16(p + 50);
  h.bricksDrawn = get32(p + 52);
  h.payloadBytes = get32(p + 56);
  if (const std::uint32_t reserved = get32(p + 60); reserved != 0) {
    reject("reserved field at offset 60 is " + std::to_string(reserved) + ", not 0");
  }
  if (h.payloadBytes != n - headerBytes) {
    reject("payload_bytes " + std::to_string(h.payloadBytes) + " disagrees with the " +
           std::to_string(n - headerBytes) + " bytes after the " + std::to_string(headerBytes) +
           "-byte header");
  }
  if (payloadOffset) *payloadOffset = headerBytes;
  return h;
}

std::string toString(const FrameHeader& h) {
  std::string s = "frame " + std::to_string(h.frameId) + " req " + std::to_string(h.requestId) +
                  " " + std::string(toString(h.kind)) + " " + std::string(toString(h.view)) + " " +
                  std::to_string(h.width) + "x" + std::to_string(h.height) + " " +
                  std::string(toString(h.encoding)) + " " + std::to_string(h.payloadBytes) +
                  " B, complete " + (h.complete ? "yes" : "no") + " (" + num(h.completeness) +
                  "), render " + num(h.renderMs) + " ms, encode " + num(h.encodeMs) +
                  " ms, server " + num(h.serverMs) + " ms, bricks " + std::to_string(h.bricksDrawn);
  if (h.finestLevel != 0xFFFF) {
    s += ", levels " + std::to_string(h.finestLevel) + ".." + std::to_string(h.coarsestLevel);
  }
  return s;
}

}  // namespace volstream::protocol
