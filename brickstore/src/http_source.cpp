// HttpSource: a store's bytes over HTTP(S) through libcurl (issue 13;
// brickstore/HTTP.md). One suffix Range GET at opening learns size and ETag and
// keeps the object's tail (footer, section directory, usually the sections);
// every other read is one `Range: bytes=a-b` GET on a pooled easy handle, whose
// keep-alive connection the next read reuses. Every 206 is checked against the
// opening (Content-Range total, ETag; If-Match is sent too), so bytes of two
// versions of the object are never mixed.
#include <volstream/brickstore/http_source.h>

#include <curl/curl.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <charconv>
#include <condition_variable>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <new>
#include <optional>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {
namespace {

// ---- error categories ------------------------------------------------------

bool isIoFailed(const std::error_condition& c) noexcept {
  return c.category() == conditionCategory() && c.value() == int(Condition::kIoFailed);
}

// A libcurl transport failure (refused, reset, timed out, TLS): CURLcode values.
class CurlCategory final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.curl"; }
  std::string message(int value) const override {
    return curl_easy_strerror(static_cast<CURLcode>(value));
  }
  bool equivalent(int, const std::error_condition& c) const noexcept override {
    return isIoFailed(c);
  }
};

// An HTTP status without an Errc of its own (a 5xx after the retries, a 400):
// the status code is the value.
class HttpStatusCategory final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.http"; }
  std::string message(int value) const override {
    return fmt::format("unexpected HTTP status {}", value);
  }
  bool equivalent(int, const std::error_condition& c) const noexcept override {
    return isIoFailed(c);
  }
};

const std::error_category& curlCategory() {
  static const CurlCategory c;
  return c;
}

const std::error_category& httpStatusCategory() {
  static const HttpStatusCategory c;
  return c;
}

void initCurlOnce() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

// ---- small parsers -----------------------------------------------------------

bool iequalsPrefix(std::string_view s, std::string_view prefix) {
  if (s.size() < prefix.size()) return false;
  for (std::size_t i = 0; i < prefix.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(s[i])) !=
        std::tolower(static_cast<unsigned char>(prefix[i])))
      return false;
  return true;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() &&
         (s.back() == '\r' || s.back() == '\n' || s.back() == ' ' || s.back() == '\t'))
    s.remove_suffix(1);
  return s;
}

bool parseU64(std::string_view s, std::uint64_t& out) {
  if (s.empty()) return false;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
  return ec == std::errc{} && p == s.data() + s.size();
}

// "bytes FIRST-LAST/TOTAL" (RFC 9110 14.4); TOTAL may be "*" (unknown), and a
// 416 carries "bytes */TOTAL".
struct ContentRange {
  std::optional<std::uint64_t> first, last, total;
};

std::optional<ContentRange> parseContentRange(std::string_view v) {
  if (!iequalsPrefix(v, "bytes ")) return std::nullopt;
  v.remove_prefix(6);
  const auto slash = v.find('/');
  if (slash == std::string_view::npos) return std::nullopt;
  ContentRange r;
  const std::string_view span = v.substr(0, slash), total = v.substr(slash + 1);
  if (total != "*") {
    std::uint64_t t = 0;
    if (!parseU64(total, t)) return std::nullopt;
    r.total = t;
  }
  if (span != "*") {
    const auto dash = span.find('-');
    std::uint64_t a = 0, b = 0;
    if (dash == std::string_view::npos || !parseU64(span.substr(0, dash), a) ||
        !parseU64(span.substr(dash + 1), b) || b < a)
      return std::nullopt;
    r.first = a;
    r.last = b;
  }
  return r;
}

std::string getenvOr(const char* a, const char* b) {
  if (const char* v = std::getenv(a); v && *v) return v;
  if (const char* v = std::getenv(b); v && *v) return v;
  return {};
}

// ---- one exchange ------------------------------------------------------------

// What one request expects and what its response said. The write callback
// checks the status and headers once, at the first body byte, and refuses the
// body (aborting the transfer) when they do not match the opening.
struct Exchange {
  // The request.
  std::string range;  // "bytes=..." value
  std::uint64_t first = 0;
  std::uint64_t length = 0;                // bytes asked for (0: a suffix request)
  std::span<std::byte> out;                // where a ranged body goes
  std::vector<std::byte>* grow = nullptr;  // the opening: the body is appended here
  std::size_t growLimit = 0;
  std::optional<std::uint64_t> expectTotal;  // the size at opening
  std::string expectEtag;                    // the ETag at opening ("" if none)
  std::string expectLastModified;            // used when there is no ETag

  // The response (reset by every status line: redirects, 100 Continue).
  long status = 0;
  std::optional<ContentRange> contentRange;
  std::string etag, lastModified;
  bool checked = false;
  std::error_code refused;  // set by the callback when it refuses the body
  std::size_t received = 0;

  void resetResponse() {
    status = 0;
    contentRange.reset();
    etag.clear();
    lastModified.clear();
    checked = false;
    refused.clear();
    received = 0;
  }

  // A 206 that belongs to this request and to the opened version.
  std::error_code checkPartial() const {
    if (!contentRange || !contentRange->first || !contentRange->last)
      return make_error_code(Errc::kIo);  // a 206 without a usable Content-Range
    if (expectTotal && (!contentRange->total || *contentRange->total != *expectTotal))
      return make_error_code(Errc::kSourceChanged);
    if (!expectEtag.empty() && etag != expectEtag) return make_error_code(Errc::kSourceChanged);
    if (expectEtag.empty() && !expectLastModified.empty() && lastModified != expectLastModified)
      return make_error_code(Errc::kSourceChanged);
    if (length > 0 && (*contentRange->first != first || *contentRange->last >= first + length))
      return make_error_code(Errc::kIo);  // not the bytes asked for
    return {};
  }

  static std::size_t onHeader(char* data, std::size_t size, std::size_t n, void* user) {
    auto& ex = *static_cast<Exchange*>(user);
    const std::string_view line(data, size * n);
    if (iequalsPrefix(line, "HTTP/")) {
      ex.resetResponse();
      const auto sp = line.find(' ');
      if (sp != std::string_view::npos) {
        std::uint64_t code = 0;
        const std::string_view rest = line.substr(sp + 1, 3);
        if (parseU64(rest, code)) ex.status = long(code);
      }
    } else if (iequalsPrefix(line, "content-range:")) {
      ex.contentRange = parseContentRange(trim(line.substr(14)));
    } else if (iequalsPrefix(line, "etag:")) {
      ex.etag = std::string(trim(line.substr(5)));
    } else if (iequalsPrefix(line, "last-modified:")) {
      ex.lastModified = std::string(trim(line.substr(14)));
    }
    return size * n;
  }

  static std::size_t onBody(char* data, std::size_t size, std::size_t n, void* user) {
    auto& ex = *static_cast<Exchange*>(user);
    const std::size_t bytes = size * n;
    if (ex.status == 200 && !ex.grow) {
      ex.refused = make_error_code(Errc::kIo);  // Range ignored: not the whole object, stop
      return 0;
    }
    if (ex.status != 206 && ex.status != 200) return bytes;  // an error page: dropped
    if (!ex.checked) {
      ex.checked = true;
      if (ex.status == 206) ex.refused = ex.checkPartial();
      if (ex.refused) return 0;  // aborts the transfer (CURLE_WRITE_ERROR)
    }
    if (ex.grow) {
      if (ex.grow->size() + bytes > ex.growLimit) {
        ex.refused = make_error_code(Errc::kIo);  // a 200 larger than the tail we keep
        return 0;
      }
      const auto* p = reinterpret_cast<const std::byte*>(data);
      ex.grow->insert(ex.grow->end(), p, p + bytes);
    } else {
      if (bytes > ex.out.size() - ex.received) {
        ex.refused = make_error_code(Errc::kIo);  // more than asked for
        return 0;
      }
      std::memcpy(ex.out.data() + ex.received, data, bytes);
    }
    ex.received += bytes;
    return bytes;
  }
};

// How one attempt ended.
struct Attempt {
  std::error_code error;  // {} on success (206, or 200 at the opening)
  bool retry = false;     // transient: worth another try after the back-off
  std::string detail;     // curl's error text or the status, for open's message
};

bool transientCurlError(CURLcode c) {
  switch (c) {
    case CURLE_COULDNT_CONNECT:
    case CURLE_COULDNT_RESOLVE_HOST:
    case CURLE_OPERATION_TIMEDOUT:
    case CURLE_RECV_ERROR:
    case CURLE_SEND_ERROR:
    case CURLE_GOT_NOTHING:
    case CURLE_PARTIAL_FILE:
    case CURLE_HTTP2:
    case CURLE_HTTP2_STREAM:
    case CURLE_SSL_CONNECT_ERROR:
      return true;
    default:
      return false;
  }
}

std::error_code statusError(long status) {
  switch (status) {
    case 401:
    case 403:
      return make_error_code(Errc::kAccessDenied);
    case 404:
    case 410:
      return make_error_code(Errc::kNotFound);
    case 412:  // If-Match failed: the ETag changed
      return make_error_code(Errc::kSourceChanged);
    case 416:
      return make_error_code(Errc::kRangeRejected);
    default:
      return {int(status), httpStatusCategory()};
  }
}

// ---- the source ----------------------------------------------------------------

class CurlHttpSource final : public HttpSource {
 public:
  CurlHttpSource(const std::string& url, const HttpOptions& options)
      : url_(url), options_(options) {
    initCurlOnce();
    if (!isHttpUrl(url))
      throw Error(Errc::kInvalidArgument, fmt::format("{}: not an http:// or https:// URL", url));
    options_.maxConnections = std::max(1, options_.maxConnections);
    options_.maxAttempts = std::max(1, options_.maxAttempts);
    options_.tailBytes = std::max<std::size_t>(options_.tailBytes, 1);
    if (!options_.awsSigV4.empty()) {
      const std::string key = getenvOr("VS_S3_ACCESS_KEY_ID", "AWS_ACCESS_KEY_ID");
      const std::string secret = getenvOr("VS_S3_SECRET_ACCESS_KEY", "AWS_SECRET_ACCESS_KEY");
      if (key.empty() || secret.empty())
        throw Error(Errc::kInvalidArgument,
                    fmt::format("{}: S3 signing ({}, VS_S3_SIGV4) needs VS_S3_ACCESS_KEY_ID and "
                                "VS_S3_SECRET_ACCESS_KEY (or AWS_ACCESS_KEY_ID and "
                                "AWS_SECRET_ACCESS_KEY) in the environment",
                                url, options_.awsSigV4));
      userPwd_ = key + ":" + secret;
      sessionToken_ = getenvOr("VS_S3_SESSION_TOKEN", "AWS_SESSION_TOKEN");
    }
    try {
      openTail();
    } catch (...) {
      // A constructor that throws runs no destructor: the opening's handle goes here.
      for (CURL* h : idle_) curl_easy_cleanup(h);
      idle_.clear();
      throw;
    }
  }

  ~CurlHttpSource() override {
    for (CURL* h : idle_) curl_easy_cleanup(h);
  }
  CurlHttpSource(const CurlHttpSource&) = delete;
  CurlHttpSource& operator=(const CurlHttpSource&) = delete;

  const std::string& name() const override { return url_; }
  std::uint64_t size() const override { return size_; }
  std::string identity() const override { return identity_; }
  ReadHints readHints() const override {
    return {options_.coalesceGapBytes, options_.coalesceMaxBytes};
  }

  HttpStats stats() const override {
    HttpStats s;
    s.requests = requests_.load();
    s.retries = retries_.load();
    s.bytesFetched = bytesFetched_.load();
    s.cacheHits = cacheHits_.load();
    return s;
  }

  IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    try {
      if (out.empty() || offset >= size_) return {0, {}};
      std::uint64_t length = std::min<std::uint64_t>(out.size(), size_ - offset);
      if (offset >= tailStart_) {  // the tail kept from the opening
        std::memcpy(out.data(), tail_.data() + (offset - tailStart_), std::size_t(length));
        ++cacheHits_;
        return {std::size_t(length), {}};
      }
      // Stop where the kept tail begins; the caller's next read is served from it.
      length = std::min(length, tailStart_ - offset);
      Exchange ex;
      ex.first = offset;
      ex.length = length;
      ex.range = fmt::format("bytes={}-{}", offset, offset + length - 1);
      ex.out = out.first(std::size_t(length));
      ex.expectTotal = size_;
      ex.expectEtag = etag_;
      ex.expectLastModified = lastModified_;
      const Attempt a = perform(ex);
      // Bytes already checked and received are good even if the transfer broke
      // off: a short read, the caller asks again for the rest.
      if (a.error && ex.received > 0 && !ex.refused) return {ex.received, {}};
      if (a.error) return {0, a.error};
      return {ex.received, {}};
    } catch (...) {  // bad_alloc from fmt or curl_slist: readSome never throws
      return {0, make_error_code(Errc::kIo)};
    }
  }

 private:
  // The opening: a suffix request for the last tailBytes, retried like any read.
  void openTail() {
    Exchange ex;
    ex.range = fmt::format("bytes=-{}", options_.tailBytes);
    ex.grow = &tail_;
    ex.growLimit = options_.tailBytes;
    const Attempt a = perform(ex);
    if (a.error == Errc::kRangeRejected && ex.contentRange && ex.contentRange->total &&
        *ex.contentRange->total == 0) {
      // An empty object: a suffix range of it is unsatisfiable (RFC 9110 14.1.2).
      size_ = 0;
    } else if (a.error) {
      std::string why = a.error.message();
      if (a.error == Errc::kIo && ex.status == 200)
        why = fmt::format(
            "the server ignores Range requests and the object is larger than {} "
            "bytes",
            options_.tailBytes);
      else if (a.error.category() == curlCategory() && !a.detail.empty())
        why = a.detail;
      throw Error(toErrc(a.error), fmt::format("{}: cannot open: {}", url_, why));
    } else if (ex.status == 200) {
      size_ = tail_.size();  // the whole object came back; nothing more to fetch
      tailStart_ = 0;
    } else {
      const ContentRange& r = *ex.contentRange;
      if (!r.total || *r.last + 1 != *r.total || tail_.size() != *r.last - *r.first + 1)
        throw Error(Errc::kIo, fmt::format("{}: cannot open: the answer to a suffix range "
                                           "request is not the end of the object",
                                           url_));
      size_ = *r.total;
      tailStart_ = *r.first;
    }
    if (size_ == 0) tailStart_ = 0;
    etag_ = ex.etag;
    lastModified_ = ex.lastModified;
    if (!etag_.empty())
      identity_ = etag_;
    else
      identity_ = fmt::format("{} {} bytes", lastModified_, size_);
    // If-Match uses the strong comparison; a weak ETag would never match it.
    ifMatch_ = !etag_.empty() && !etag_.starts_with("W/");
  }

  // One request with retries and back-off. Never throws but for bad_alloc.
  Attempt perform(Exchange& ex) const {
    Attempt a;
    for (int attempt = 0; attempt < options_.maxAttempts; ++attempt) {
      if (attempt > 0) {
        ++retries_;
        std::this_thread::sleep_for(options_.firstBackoff * (1 << std::min(attempt - 1, 16)));
      }
      if (ex.grow) ex.grow->clear();
      a = performOnce(ex);
      if (!a.retry) return a;
      if (ex.received > 0 && !ex.grow && !ex.refused) return a;  // a short read, kept
    }
    return a;
  }

  Attempt performOnce(Exchange& ex) const {
    ex.resetResponse();
    Lease lease(*this);
    CURL* h = lease.handle;
    curl_slist* headers = nullptr;
    headers = curl_slist_append(headers, ("Range: " + ex.range).c_str());
    if (ifMatch_ && !ex.grow) headers = curl_slist_append(headers, ("If-Match: " + etag_).c_str());
    if (!sessionToken_.empty())
      headers = curl_slist_append(headers, ("x-amz-security-token: " + sessionToken_).c_str());
    char errorText[CURL_ERROR_SIZE] = {};
    curl_easy_setopt(h, CURLOPT_HTTPHEADER, headers);
    curl_easy_setopt(h, CURLOPT_HEADERDATA, &ex);
    curl_easy_setopt(h, CURLOPT_WRITEDATA, &ex);
    curl_easy_setopt(h, CURLOPT_ERRORBUFFER, errorText);
    ++requests_;
    const CURLcode rc = curl_easy_perform(h);
    curl_easy_setopt(h, CURLOPT_HTTPHEADER, nullptr);
    curl_easy_setopt(h, CURLOPT_ERRORBUFFER, nullptr);
    curl_slist_free_all(headers);
    bytesFetched_ += ex.received;

    Attempt a;
    if (ex.refused) {  // our own check stopped the body
      a.error = ex.refused;
      return a;
    }
    if (rc != CURLE_OK) {
      a.error = {int(rc), curlCategory()};
      a.retry = transientCurlError(rc);
      a.detail = errorText[0] ? std::string(errorText) : a.error.message();
      return a;
    }
    if (ex.status == 206 || (ex.grow && ex.status == 200)) {
      if (ex.status == 206 && !ex.checked) a.error = ex.checkPartial();  // an empty body
      return a;
    }
    if (ex.status == 200) {  // to a ranged read: the server ignored Range
      a.error = make_error_code(Errc::kIo);
      return a;
    }
    a.error = statusError(ex.status);
    a.retry = ex.status >= 500 || ex.status == 408 || ex.status == 429;
    a.detail = fmt::format("HTTP {}", ex.status);
    return a;
  }

  CURL* newHandle() const {
    CURL* h = curl_easy_init();
    if (!h) throw std::bad_alloc();
    curl_easy_setopt(h, CURLOPT_URL, url_.c_str());
    curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);  // threads: no SIGALRM for DNS timeouts
    curl_easy_setopt(h, CURLOPT_FOLLOWLOCATION, 1L);
    curl_easy_setopt(h, CURLOPT_MAXREDIRS, 5L);
#if LIBCURL_VERSION_NUM >= 0x075500
    curl_easy_setopt(h, CURLOPT_PROTOCOLS_STR, "http,https");
    curl_easy_setopt(h, CURLOPT_REDIR_PROTOCOLS_STR, "http,https");
#endif
    curl_easy_setopt(h, CURLOPT_HTTP_VERSION, long(CURL_HTTP_VERSION_2TLS));
    curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT_MS, long(options_.connectTimeout.count()));
    curl_easy_setopt(h, CURLOPT_LOW_SPEED_LIMIT, 1L);
    curl_easy_setopt(h, CURLOPT_LOW_SPEED_TIME,
                     long(std::max<std::int64_t>(1, (options_.stallTimeout.count() + 999) / 1000)));
    curl_easy_setopt(h, CURLOPT_TCP_KEEPALIVE, 1L);
    curl_easy_setopt(h, CURLOPT_USERAGENT, options_.userAgent.c_str());
    curl_easy_setopt(h, CURLOPT_SSL_VERIFYPEER, options_.verifyTls ? 1L : 0L);
    curl_easy_setopt(h, CURLOPT_SSL_VERIFYHOST, options_.verifyTls ? 2L : 0L);
    if (!options_.caFile.empty()) curl_easy_setopt(h, CURLOPT_CAINFO, options_.caFile.c_str());
    curl_easy_setopt(h, CURLOPT_HEADERFUNCTION, &Exchange::onHeader);
    curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, &Exchange::onBody);
    if (!options_.awsSigV4.empty()) {
      curl_easy_setopt(h, CURLOPT_AWS_SIGV4, options_.awsSigV4.c_str());
      curl_easy_setopt(h, CURLOPT_USERPWD, userPwd_.c_str());
    }
    return h;
  }

  // An easy handle (and its keep-alive connection) for one request; waits while
  // maxConnections are busy.
  struct Lease {
    explicit Lease(const CurlHttpSource& s) : source(s) {
      std::unique_lock lock(s.poolMutex_);
      s.poolFree_.wait(lock,
                       [&] { return !s.idle_.empty() || s.created_ < s.options_.maxConnections; });
      if (!s.idle_.empty()) {
        handle = s.idle_.back();
        s.idle_.pop_back();
      } else {
        ++s.created_;
        lock.unlock();
        try {
          handle = s.newHandle();
        } catch (...) {
          lock.lock();
          --s.created_;
          s.poolFree_.notify_one();
          throw;
        }
      }
    }
    ~Lease() {
      {
        std::lock_guard lock(source.poolMutex_);
        source.idle_.push_back(handle);
      }
      source.poolFree_.notify_one();
    }
    Lease(const Lease&) = delete;
    Lease& operator=(const Lease&) = delete;
    const CurlHttpSource& source;
    CURL* handle = nullptr;
  };

  std::string url_;
  HttpOptions options_;
  std::string userPwd_, sessionToken_;
  // Fixed after the constructor: read without a lock.
  std::uint64_t size_ = 0;
  std::uint64_t tailStart_ = 0;
  std::vector<std::byte> tail_;
  std::string etag_, lastModified_, identity_;
  bool ifMatch_ = false;

  mutable std::mutex poolMutex_;
  mutable std::condition_variable poolFree_;
  mutable std::vector<CURL*> idle_;
  mutable int created_ = 0;

  mutable std::atomic<std::uint64_t> requests_{0}, retries_{0}, bytesFetched_{0}, cacheHits_{0};
};

}  // namespace

HttpOptions HttpOptions::fromEnvironment() {
  HttpOptions o;
  if (const char* v = std::getenv("VS_S3_SIGV4"); v && *v) o.awsSigV4 = v;
  return o;
}

bool isHttpUrl(std::string_view s) {
  return iequalsPrefix(s, "http://") || iequalsPrefix(s, "https://");
}

std::shared_ptr<const HttpSource> openHttpSource(const std::string& url,
                                                 const HttpOptions& options) {
  return std::make_shared<CurlHttpSource>(url, options);
}

std::shared_ptr<const ByteSource> openByteSource(const std::string& pathOrUrl) {
  if (isHttpUrl(pathOrUrl)) return openHttpSource(pathOrUrl, HttpOptions::fromEnvironment());
  return openFileSource(pathOrUrl);
}

}  // namespace volstream::brickstore
