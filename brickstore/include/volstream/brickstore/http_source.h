// Stores read over HTTP(S) (issue 13): a ByteSource whose reads are Range GETs
// through libcurl, and openByteSource, which picks a file or an HTTP source by
// the string's scheme. brickstore/HTTP.md describes the requests, retries,
// errors and S3 signing.
//
//   auto store = brickstore::Store::open("https://bucket.example.org/head.vbs");
//   // (Store::open(path) calls openByteSource; or, with options:)
//   auto source = brickstore::openHttpSource(url, brickstore::HttpOptions::fromEnvironment());
//   auto store = brickstore::Store::open(source, codecs);
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

#include <volstream/brickstore/byte_source.h>

namespace volstream::brickstore {

/// How an HTTP source connects, retries and signs. The defaults suit an object
/// store or nginx on a LAN or WAN.
struct HttpOptions {
  /// Requests in flight at once (one curl handle and keep-alive connection each);
  /// further readSome calls wait for a free one.
  int maxConnections = 8;
  /// Tries per request: transport failures (refused, reset, timed out) and 5xx
  /// are retried after firstBackoff, doubling each time (0.1, 0.2, 0.4 s).
  int maxAttempts = 4;
  std::chrono::milliseconds firstBackoff{100};
  std::chrono::milliseconds connectTimeout{5'000};
  /// A transfer that moves no byte for this long is abandoned (and retried).
  std::chrono::milliseconds stallTimeout{15'000};
  /// Bytes of the object's end fetched by the opening suffix request and kept:
  /// footer, section directory and, for most stores, the sections themselves,
  /// so opening a store costs two or three requests.
  std::size_t tailBytes = 256 * 1024;
  /// Coalescing (readHints(), used by the CPU brick cache's loaders): bricks
  /// whose payloads lie at most coalesceGapBytes apart are fetched with one
  /// Range GET spanning at most coalesceMaxBytes. At 20-80 ms a round trip
  /// costs as much as a few MB of transfer, so reading a gap of 64 KiB is
  /// cheaper than a second request. coalesceMaxBytes 0: one request per brick.
  std::uint64_t coalesceGapBytes = 64 * 1024;
  std::uint64_t coalesceMaxBytes = 1024 * 1024;
  /// Verify the server's TLS certificate (https).
  bool verifyTls = true;
  /// Non-empty: the CA certificates (PEM) to verify it against instead of the
  /// system's (a private CA, a test's self-signed certificate).
  std::string caFile;
  /// Non-empty: sign every request with AWS SigV4 (libcurl CURLOPT_AWS_SIGV4),
  /// e.g. "aws:amz:us-east-1:s3"; the credentials come from the environment
  /// (see fromEnvironment) and must be set.
  std::string awsSigV4;
  /// User agent sent with every request.
  std::string userAgent = "volstream";

  /// The defaults, with awsSigV4 from VS_S3_SIGV4 if that is set (credentials:
  /// VS_S3_ACCESS_KEY_ID / VS_S3_SECRET_ACCESS_KEY / VS_S3_SESSION_TOKEN, else
  /// AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY / AWS_SESSION_TOKEN).
  static HttpOptions fromEnvironment();
};

/// Counters of one HTTP source, for tests and benchmarks.
struct HttpStats {
  std::uint64_t requests = 0;      ///< HTTP requests sent, retries included
  std::uint64_t retries = 0;       ///< of which repeated after a failure
  std::uint64_t bytesFetched = 0;  ///< body bytes received
  std::uint64_t cacheHits = 0;     ///< readSome calls answered from the kept tail
};

/// A ByteSource over one HTTP(S) object. size() and identity() (the ETag, else
/// Last-Modified and size) are those of the opening response; every later
/// response must agree (Content-Range total and ETag, and If-Match is sent),
/// else the read fails with Errc::kSourceChanged: bytes of two versions are
/// never mixed. Thread-safe, never throws (after construction).
class HttpSource : public ByteSource {
 public:
  /// Counters so far (a consistent snapshot is not promised across fields).
  virtual HttpStats stats() const = 0;
};

/// True when `pathOrUrl` starts with "http://" or "https://" (any case).
bool isHttpUrl(std::string_view pathOrUrl);

/// Opens an http:// or https:// object: one suffix Range GET learns its size
/// and ETag and keeps its last options.tailBytes. Throws Error naming the URL
/// and the problem, one line: kNotFound (404), kAccessDenied (401, 403),
/// kRangeRejected (416), kInvalidArgument (not an http(s) URL, signing
/// asked for without credentials), kIo (transport failure after the retries,
/// another status, or a server that ignores Range requests for an object
/// larger than tailBytes).
std::shared_ptr<const HttpSource> openHttpSource(const std::string& url,
                                                 const HttpOptions& options = {});

/// openHttpSource(pathOrUrl, HttpOptions::fromEnvironment()) for an http(s)
/// URL, else openFileSource(pathOrUrl). Throws as those do.
std::shared_ptr<const ByteSource> openByteSource(const std::string& pathOrUrl);

}  // namespace volstream::brickstore
