#include "server_url.h"

#include <cctype>

#include "client_error.h"

namespace volstream::client {
namespace {

int hexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

std::string percentDecode(std::string_view s) {
  std::string out;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '%') {
      const int hi = i + 2 < s.size() ? hexValue(s[i + 1]) : -1;
      const int lo = i + 2 < s.size() ? hexValue(s[i + 2]) : -1;
      if (hi < 0 || lo < 0) throw ClientError("bad percent escape in the URL's query");
      out += char(hi * 16 + lo);
      i += 2;
    } else if (s[i] == '+') {
      out += ' ';
    } else {
      out += s[i];
    }
  }
  return out;
}

}  // namespace

std::string ServerAddress::toString() const {
  const bool v6 = host.find(':') != std::string::npos;
  return "ws://" + (v6 ? "[" + host + "]" : host) + ":" + port + target;
}

ServerAddress parseServerUrl(std::string_view url) {
  const std::string original(url);
  ServerAddress a;
  bool page = false;
  if (url.starts_with("http://")) {
    page = true;
    url.remove_prefix(7);
  } else if (url.starts_with("ws://")) {
    url.remove_prefix(5);
  } else if (url.starts_with("https://") || url.starts_with("wss://")) {
    throw ClientError("TLS is not supported: " + original + " (use the http:// or ws:// URL)");
  } else {
    throw ClientError("URL " + original + " must start with http:// or ws://");
  }
  std::string_view query;
  if (auto q = url.find('?'); q != std::string_view::npos) {
    query = url.substr(q + 1);
    url = url.substr(0, q);
  }
  if (auto f = query.find('#'); f != std::string_view::npos) query = query.substr(0, f);
  std::string_view authority = url, path = "/";
  if (auto slash = url.find('/'); slash != std::string_view::npos) {
    authority = url.substr(0, slash);
    path = url.substr(slash);
  }
  if (authority.empty()) throw ClientError("URL " + original + " has no host");
  if (authority.front() == '[') {
    const auto close = authority.find(']');
    if (close == std::string_view::npos) throw ClientError("URL " + original + ": unclosed [");
    a.host = std::string(authority.substr(1, close - 1));
    authority.remove_prefix(close + 1);
    if (!authority.empty() && authority.front() != ':') {
      throw ClientError("URL " + original + ": junk after ]");
    }
    a.port = authority.empty() ? "80" : std::string(authority.substr(1));
  } else if (auto colon = authority.rfind(':'); colon != std::string_view::npos) {
    a.host = std::string(authority.substr(0, colon));
    a.port = std::string(authority.substr(colon + 1));
  } else {
    a.host = std::string(authority);
    a.port = "80";
  }
  if (a.host.empty()) throw ClientError("URL " + original + " has no host");
  if (a.port.empty() || a.port.size() > 5 ||
      a.port.find_first_not_of("0123456789") != std::string::npos || std::stoi(a.port) == 0 ||
      std::stoi(a.port) > 65535) {
    throw ClientError("URL " + original + ": port '" + a.port + "' is not in 1..65535");
  }
  // The page lives at "/", the session at "/ws" (PROTOCOL.md "Transport").
  a.target = page ? "/ws" : std::string(path);
  while (!query.empty()) {
    const auto amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    if (pair.starts_with("token=")) a.token = percentDecode(pair.substr(6));
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return a;
}

}  // namespace volstream::client
