// Stores read over HTTP (issue 13) from a real nginx the test starts on a
// loopback port (tests/support/nginx_server.h; the test fails when nginx is
// missing). Every brick read over HTTP equals the local file's; opening costs a
// bounded number of requests; a corrupted brick, a stopped server, 404, 403, a
// truncated object, an object replaced or truncated after opening and a server
// that ignores Range each give a specific error and never a crash; reads run
// concurrently on a bounded pool of keep-alive connections.
#include <volstream/brickstore/http_source.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/store_access.h>

#include "brickstore_testing.h"
#include "nginx_server.h"
#include "test_dir.h"

namespace volstream::brickstore {
namespace {

using namespace std::chrono_literals;
using testing::NginxServer;

void buildPhantom(const std::string& path, PhantomKind kind, Dims dims = {40, 36, 30}) {
  auto src = makePhantomSource({kind, dims, VoxelType::kU16});
  BuildOptions o;
  o.brickSize = 8;
  o.threads = 1;
  o.codec = "zstd";
  buildStore(*src, path, o, codec::CodecRegistry::withBuiltins());
}

// Sets a file's mtime well away from now, so nginx's ETag ("mtime-size")
// differs from that of a file written in the same second.
void shiftMtime(const std::filesystem::path& p, std::chrono::seconds by) {
  std::filesystem::last_write_time(p, std::filesystem::last_write_time(p) + by);
}

class HttpStore : public ::testing::Test {
 protected:
  static constexpr const char* kExtraConfig =
      "location = /denied.vbs { return 403; }\n"
      "    location /private/ { deny all; }\n"
      "    location /noetag/ { etag off; }\n"
      "    location /norange/ { max_ranges 0; }\n";

  void SetUp() override {
    std::filesystem::create_directories(www_ / "noetag");
    std::filesystem::create_directories(www_ / "norange");
    std::filesystem::create_directories(www_ / "private");
    buildPhantom(local_, PhantomKind::kSheppLogan);
    std::filesystem::copy_file(local_, www_ / "good.vbs");
    reference_ = Store::open(local_, codecs_);
    for (std::uint64_t n = 0; n < reference_->layout().totalBricks(); ++n)
      if (!reference_->info(n).empty()) stored_.push_back(reference_->layout().keyAt(n));
    ASSERT_GT(stored_.size(), 8u);
    nginx_.start();  // throws (the test fails) when nginx is missing
  }

  // Every brick of `s` (payload and decoded voxels) equals the local file's,
  // except `except`.
  void expectSameBricks(const Store& s, std::optional<BrickKey> except = std::nullopt) {
    std::vector<std::byte> a, b;
    std::vector<std::byte> va(s.brickShape().byteSize()), vb(va.size());
    for (std::uint64_t n = 0; n < reference_->layout().totalBricks(); ++n) {
      const BrickKey key = reference_->layout().keyAt(n);
      if (except && key == *except) continue;
      ASSERT_FALSE(reference_->readBrick(key, codecs_, vb)) << key.toString();
      BrickReadError err;
      ASSERT_FALSE(s.readBrick(key, codecs_, va, &err)) << err.toString();
      ASSERT_EQ(va, vb) << key.toString();
      if (reference_->info(n).empty()) continue;
      ASSERT_FALSE(reference_->readPayload(key, b));
      ASSERT_FALSE(s.readPayload(key, a, &err)) << err.toString();
      ASSERT_EQ(a, b) << key.toString();
    }
  }

  // Options whose kept tail (1 KiB) holds only the footer and directory of the
  // 30 KB test store, so brick reads go to nginx.
  static HttpOptions smallTail() {
    HttpOptions o;
    o.tailBytes = 1024;
    return o;
  }
  std::shared_ptr<const Store> openRemote(const std::string& name, HttpOptions o = smallTail()) {
    return Store::open(openHttpSource(nginx_.url(name), o), codecs_);
  }

  const HttpStats stats(const Store& s) {
    return dynamic_cast<const HttpSource&>(s.source()).stats();
  }

  testing::TestDir dir_;
  std::filesystem::path www_ = dir_.path() / "www";
  std::string local_ = dir_.file("good.vbs");
  NginxServer nginx_{dir_.path() / "nginx", www_, kExtraConfig};
  codec::CodecRegistry codecs_ = codec::CodecRegistry::withBuiltins();
  std::shared_ptr<const Store> reference_;
  std::vector<BrickKey> stored_;
};

TEST(HttpUrl, IsRecognisedByItsSchemeOnly) {
  EXPECT_TRUE(isHttpUrl("http://127.0.0.1/x.vbs"));
  EXPECT_TRUE(isHttpUrl("HTTPS://bucket.example.org/x.vbs"));
  EXPECT_FALSE(isHttpUrl("store.vbs"));
  EXPECT_FALSE(isHttpUrl("/data/http://x.vbs"));
  EXPECT_FALSE(isHttpUrl("ftp://host/x.vbs"));
  testing::expectError([] { openHttpSource("ftp://host/x.vbs"); }, Errc::kInvalidArgument,
                       "not an http:// or https:// URL");
}

TEST_F(HttpStore, EveryBrickReadsTheSameBytesAsTheLocalFile) {
  const std::string url = nginx_.url("good.vbs");
  const auto s = Store::open(url, codecs_);  // Store::open(path) takes URLs too
  EXPECT_EQ(s->path(), url);
  EXPECT_EQ(s->fileSize(), reference_->fileSize());
  EXPECT_EQ(s->metadata(), reference_->metadata());
  EXPECT_EQ(s->header().dims, reference_->header().dims);
  EXPECT_EQ(s->layout().totalBricks(), reference_->layout().totalBricks());
  EXPECT_FALSE(s->source().identity().empty());  // nginx's ETag
  EXPECT_EQ(s->source().identity().front(), '"');
  expectSameBricks(*s);  // from the tail kept at opening (the store is 30 KB)
  const auto fetched = openRemote("good.vbs");  // a request per brick
  expectSameBricks(*fetched);
  EXPECT_GT(stats(*fetched).requests, stored_.size());

  const VerifyReport local = verifyStore(*reference_, codecs_);
  const VerifyReport remote = verifyStore(*fetched, codecs_);
  EXPECT_EQ(remote.failures, 0u);
  EXPECT_EQ(remote.bricksChecked, local.bricksChecked);
  EXPECT_EQ(remote.bytesChecked, local.bytesChecked);
}

TEST_F(HttpStore, OpeningCostsOneRequestForASmallStoreAndThreeForALargeOne) {
  // Default options: the suffix request (256 KiB) holds this whole store.
  ASSERT_LT(reference_->fileSize(), HttpOptions{}.tailBytes);
  {
    nginx_.clearAccessLog();
    auto source = openHttpSource(nginx_.url("good.vbs"));
    const auto s = Store::open(source, codecs_);
    EXPECT_EQ(source->stats().requests, 1u);
    EXPECT_EQ(nginx_.requestCount(1), 1u);
  }
  // A tail too small for the sections: suffix (footer, directory), header, and
  // one request for all sections together.
  HttpOptions small;
  small.tailBytes = 1024;
  nginx_.clearAccessLog();
  auto source = openHttpSource(nginx_.url("good.vbs"), small);
  const auto s = Store::open(source, codecs_);
  EXPECT_EQ(source->stats().requests, 3u);
  const std::size_t logged = nginx_.requestCount(3);
  EXPECT_EQ(logged, 3u);
  const auto log = nginx_.accessLog();
  ASSERT_FALSE(log.empty());
  EXPECT_NE(log[0].find("\"bytes=-1024\""), std::string::npos) << log[0];
  for (const std::string& line : log) EXPECT_NE(line.find(" 206 "), std::string::npos) << line;
  // A brick costs one more request; the CPU cache in front (not here) saves repeats.
  std::vector<std::byte> payload;
  ASSERT_FALSE(s->readPayload(stored_[0], payload));
  EXPECT_EQ(source->stats().requests, 4u);
  std::cout << "[ info ] opening " << reference_->fileSize() << "-byte store: 1 request ("
            << "tail 256 KiB), 3 requests (tail 1 KiB); log: " << logged << " lines\n";
}

TEST_F(HttpStore, ACorruptedBrickOnTheServerFailsItsChecksumAndTheOthersStillRead) {
  const BrickKey victim = stored_[stored_.size() / 2];
  const BrickInfo info = *reference_->find(victim);
  auto bytes = testing::readBytes(local_);
  bytes[info.payloadOffset + info.payloadSize / 2] ^= std::byte{0x5a};
  testing::writeBytes((www_ / "corrupt.vbs").string(), bytes);

  const auto s = openRemote("corrupt.vbs");
  std::vector<std::byte> voxels(s->brickShape().byteSize());
  BrickReadError err;
  EXPECT_EQ(s->readBrick(victim, codecs_, voxels, &err), Errc::kChecksumMismatch);
  EXPECT_NE(err.toString().find(nginx_.url("corrupt.vbs")), std::string::npos) << err.toString();
  EXPECT_NE(err.toString().find(victim.toString()), std::string::npos) << err.toString();
  expectSameBricks(*s, victim);
  const VerifyReport report = verifyStore(*s, codecs_);
  EXPECT_EQ(report.failures, 1u);
}

TEST_F(HttpStore, AStoppedServerGivesATransportErrorAfterTheRetriesAndReadsWorkAfterRestart) {
  const auto s = openRemote("good.vbs");
  nginx_.stop();
  std::vector<std::byte> payload;
  BrickReadError err;
  const auto t0 = std::chrono::steady_clock::now();
  const std::error_code ec = s->readPayload(stored_[0], payload, &err);
  const auto elapsed = std::chrono::steady_clock::now() - t0;
  EXPECT_EQ(ec, Condition::kIoFailed) << ec.message();
  EXPECT_STREQ(ec.category().name(), "volstream.curl");
  EXPECT_NE(err.toString().find("connect"), std::string::npos) << err.toString();
  EXPECT_EQ(err.toString().find('\n'), std::string::npos);
  EXPECT_EQ(stats(*s).retries, 3u);  // 4 tries
  EXPECT_GE(elapsed, 650ms);         // back-off 0.1 + 0.2 + 0.4 s
  EXPECT_LT(elapsed, 5s);

  nginx_.start();
  expectSameBricks(*s);
}

TEST_F(HttpStore, TheServerStoppedMidReadFailsOnlyReadsAndTheyRecoverAfterRestart) {
  HttpOptions o = smallTail();
  o.maxAttempts = 2;
  o.firstBackoff = 20ms;
  const auto s = openRemote("good.vbs", o);
  std::atomic<bool> stop{false};
  std::atomic<int> ok{0}, failed{0}, wrong{0};
  std::vector<std::thread> readers;
  for (int t = 0; t < 4; ++t)
    readers.emplace_back([&, t] {
      std::vector<std::byte> a, b;
      for (std::size_t i = std::size_t(t); !stop; i = (i + 1) % stored_.size()) {
        const std::error_code ec = s->readPayload(stored_[i], a);
        if (!ec) {
          (void)reference_->readPayload(stored_[i], b);
          (a == b ? ok : wrong)++;
        } else if (ec == Condition::kIoFailed) {
          ++failed;
        } else {
          ++wrong;  // never a checksum error or mixed bytes
        }
      }
    });
  std::this_thread::sleep_for(100ms);
  nginx_.stop();
  std::this_thread::sleep_for(300ms);
  const int failedWhileDown = failed;
  nginx_.start();
  std::this_thread::sleep_for(200ms);
  const int okBeforeStop = ok;
  std::this_thread::sleep_for(100ms);
  stop = true;
  for (auto& r : readers) r.join();
  EXPECT_EQ(wrong, 0);
  EXPECT_GT(failedWhileDown, 0);
  EXPECT_GT(ok, okBeforeStop);  // reading again after the restart
  expectSameBricks(*s);
}

TEST_F(HttpStore, RetriesBridgeAShortOutage) {
  HttpOptions o = smallTail();
  o.maxAttempts = 6;  // 0.1 + 0.2 + 0.4 + 0.8 + 1.6 s of back-off
  const auto s = openRemote("good.vbs", o);
  nginx_.stop();
  std::error_code ec = make_error_code(Errc::kIo);
  std::vector<std::byte> payload, want;
  std::thread reader([&] { ec = s->readPayload(stored_[1], payload); });
  std::this_thread::sleep_for(250ms);
  nginx_.start();
  reader.join();
  EXPECT_FALSE(ec) << ec.message();
  ASSERT_FALSE(reference_->readPayload(stored_[1], want));
  EXPECT_EQ(payload, want);
  EXPECT_GE(stats(*s).retries, 1u);
}

TEST_F(HttpStore, AMissingObjectIsNotFoundAtOpen) {
  const std::string url = nginx_.url("missing.vbs");
  testing::expectError([&] { Store::open(url, codecs_); }, Errc::kNotFound, {url, "404"});
}

TEST_F(HttpStore, ADeniedObjectIsAccessDeniedAtOpen) {
  std::filesystem::copy_file(local_, www_ / "denied.vbs");
  std::filesystem::copy_file(local_, www_ / "private" / "good.vbs");
  for (const std::string name : {"denied.vbs", "private/good.vbs"}) {
    const std::string url = nginx_.url(name);
    testing::expectError([&] { Store::open(url, codecs_); }, Errc::kAccessDenied, {url, "403"});
  }
}

TEST_F(HttpStore, ATruncatedObjectGivesTheSameErrorAsTheTruncatedFile) {
  auto bytes = testing::readBytes(local_);
  for (const std::size_t keep : {bytes.size() / 2, std::size_t(100), std::size_t(0)}) {
    const std::string name = "cut" + std::to_string(keep) + ".vbs";
    testing::writeBytes((www_ / name).string(), std::span(bytes).first(keep));
    Errc localErrc{}, remoteErrc{};
    std::string localWhat, remoteWhat;
    try {
      Store::open((www_ / name).string(), codecs_);
    } catch (const Error& e) {
      localErrc = e.errc();
      localWhat = e.what();
    }
    try {
      Store::open(nginx_.url(name), codecs_);
    } catch (const Error& e) {
      remoteErrc = e.errc();
      remoteWhat = e.what();
    }
    EXPECT_NE(int(localErrc), 0) << keep;
    EXPECT_EQ(remoteErrc, localErrc) << remoteWhat << " vs " << localWhat;
    // The same message but for the name.
    const std::string localName = (www_ / name).string();
    if (localWhat.starts_with(localName)) {
      EXPECT_EQ(remoteWhat, nginx_.url(name) + localWhat.substr(localName.size()));
    }
  }
}

TEST_F(HttpStore, AnObjectReplacedAfterOpeningIsReportedAndNeverMixed) {
  const auto s = openRemote("good.vbs");
  const std::string before = s->source().identity();
  // Another store at the same URL (atomic rename, as a rebuild does).
  buildPhantom(dir_.file("other.vbs"), PhantomKind::kCloud);
  shiftMtime(dir_.file("other.vbs"), 10s);
  std::filesystem::rename(dir_.file("other.vbs"), www_ / "good.vbs");

  std::vector<std::byte> payload;
  BrickReadError err;
  EXPECT_EQ(s->readPayload(stored_[0], payload, &err), Errc::kSourceChanged) << err.toString();
  EXPECT_NE(err.toString().find("changed since it was opened"), std::string::npos)
      << err.toString();
  EXPECT_EQ(err.code, Condition::kIoFailed);
  // nginx refused the read because of If-Match: no byte of the new version moved.
  EXPECT_NE(nginx_.awaitLogLine(" 412 "), "") << "no 412 in the access log";
  // A fresh open sees the new version.
  const auto again = Store::open(nginx_.url("good.vbs"), codecs_);
  EXPECT_NE(again->source().identity(), before);
  EXPECT_EQ(again->metadata().find("shepp-logan"), std::string::npos);
  EXPECT_EQ(verifyStore(*again, codecs_).failures, 0u);
}

TEST_F(HttpStore, WithoutETagsSizeChangesAreCaughtByContentRangeAnd416) {
  // nginx with `etag off`: no If-Match, the Content-Range total and
  // Last-Modified are what pin the version.
  std::filesystem::copy_file(local_, www_ / "noetag" / "good.vbs");
  const auto s = openRemote("noetag/good.vbs");
  EXPECT_EQ(s->source().identity().find('"'), std::string::npos);  // no ETag: Last-Modified
  // Cut the object in place to just past the first brick.
  const BrickInfo first = *reference_->find(stored_.front());
  const BrickInfo last = *reference_->find(stored_.back());
  ASSERT_LT(first.payloadOffset + first.payloadSize, last.payloadOffset);
  std::filesystem::resize_file(www_ / "noetag" / "good.vbs",
                               first.payloadOffset + first.payloadSize + 1);
  std::vector<std::byte> payload;
  BrickReadError err;
  // Inside the new size: a 206 whose total differs.
  EXPECT_EQ(s->readPayload(stored_.front(), payload, &err), Errc::kSourceChanged) << err.toString();
  // Past the new end: 416.
  EXPECT_EQ(s->readPayload(stored_.back(), payload, &err), Errc::kRangeRejected) << err.toString();
  EXPECT_NE(err.toString().find("416"), std::string::npos) << err.toString();
}

TEST_F(HttpStore, AServerThatIgnoresRangeIsReportedForALargeObject) {
  std::filesystem::copy_file(local_, www_ / "norange" / "good.vbs");
  HttpOptions small;
  small.tailBytes = 1024;
  const std::string url = nginx_.url("norange/good.vbs");
  testing::expectError([&] { openHttpSource(url, small); }, Errc::kIo,
                       {url, "ignores Range requests"});
  // An object no larger than the tail is read whole by the opening request.
  auto source = openHttpSource(url);
  const auto s = Store::open(source, codecs_);
  expectSameBricks(*s);
  EXPECT_EQ(source->stats().requests, 1u);
}

// The byte ranges ("bytes=a-b") of the access log's requests.
std::vector<std::pair<std::uint64_t, std::uint64_t>> loggedRanges(
    const std::vector<std::string>& log) {
  static const std::regex range("\"bytes=([0-9]+)-([0-9]+)\"");
  std::vector<std::pair<std::uint64_t, std::uint64_t>> ranges;
  for (const std::string& line : log)
    if (std::smatch m; std::regex_search(line, m, range))
      ranges.emplace_back(std::stoull(m[1]), std::stoull(m[2]));
  return ranges;
}

TEST_F(HttpStore, APrefetchOfAdjacentBricksIsCoalescedIntoFewerRequestsWithTheSameBytes) {
  std::vector<PrefetchRequest> requests;
  std::uint64_t payload = 0;
  for (const BrickKey& key : stored_) {
    requests.push_back({key, 1.0f});
    payload += reference_->find(key)->payloadSize;
  }
  // Coalescing off, on (1 MiB: the whole 30 KB store could be one request),
  // and capped at 4 KiB per request.
  for (const std::uint64_t maxBytes :
       {std::uint64_t{0}, std::uint64_t{1} << 20, std::uint64_t{4096}}) {
    SCOPED_TRACE(maxBytes);
    HttpOptions o = smallTail();
    o.coalesceMaxBytes = maxBytes;
    nginx_.clearAccessLog();
    const auto s = openRemote("good.vbs", o);
    nginx_.clearAccessLogAfter(std::size_t(stats(*s).requests));  // the open's requests
    const HttpStats before = stats(*s);
    BrickCache cache(s, codecs_, 64 << 20, 2);
    cache.prefetch(requests);
    cache.waitIdle();
    const BrickCacheCounters c = cache.counters();
    const std::uint64_t sent = stats(*s).requests - before.requests;
    const std::uint64_t body = stats(*s).bytesFetched - before.bytesFetched;
    EXPECT_EQ(c.prefetchLoads, stored_.size()) << c.toString();
    EXPECT_EQ(c.loadErrors, 0u) << c.toString();
    EXPECT_EQ(c.bytesRead, payload);
    // Every brick loaded is the local file's.
    std::vector<std::byte> want(s->brickShape().byteSize());
    for (const BrickKey& key : stored_) {
      ASSERT_FALSE(reference_->readBrick(key, codecs_, want));
      std::optional<PinnedBrick> brick = cache.tryAcquire(key);
      ASSERT_TRUE(brick.has_value()) << key.toString();
      EXPECT_TRUE(
          std::equal(want.begin(), want.end(), brick->voxels().begin(), brick->voxels().end()))
          << key.toString();
    }
    // The payloads lie back to back, so the requests carry exactly their bytes.
    EXPECT_EQ(body, payload);
    const auto ranges = loggedRanges(nginx_.accessLog(std::size_t(sent)));
    EXPECT_EQ(ranges.size(), sent);
    if (maxBytes == 0) {
      EXPECT_EQ(sent, stored_.size());
      EXPECT_EQ(c.coalescedReads, 0u);
    } else {
      EXPECT_LT(sent, stored_.size());
      EXPECT_GE(sent, payload / maxBytes);
      EXPECT_GT(c.coalescedReads, 0u);
      // No request spans more than maxBytes (every brick here is smaller).
      for (const auto& [first, last] : ranges)
        EXPECT_LE(last - first + 1, maxBytes) << first << "-" << last;
    }
    std::cout << "[ info ] prefetch of " << stored_.size() << " bricks (" << payload
              << " payload bytes), coalescing up to " << maxBytes << " B: " << sent << " requests, "
              << body << " body bytes\n";
  }
}

TEST_F(HttpStore, ACorruptBrickInsideACoalescedRequestFailsAlone) {
  const BrickKey victim = stored_[stored_.size() / 2];
  const BrickInfo info = *reference_->find(victim);
  auto bytes = testing::readBytes(local_);
  bytes[info.payloadOffset + info.payloadSize / 2] ^= std::byte{0x5a};
  testing::writeBytes((www_ / "corrupt.vbs").string(), bytes);

  const auto s = openRemote("corrupt.vbs");
  const HttpStats before = stats(*s);
  BrickCache cache(s, codecs_, 64 << 20, 1);
  std::vector<PrefetchRequest> requests;
  for (const BrickKey& key : stored_) requests.push_back({key, 1.0f});
  cache.prefetch(requests);
  cache.waitIdle();
  const BrickCacheCounters c = cache.counters();
  EXPECT_LT(stats(*s).requests - before.requests, stored_.size() / 4) << c.toString();
  EXPECT_EQ(c.loadErrors, 1u) << c.toString();
  EXPECT_EQ(cache.lastFailure(victim), std::error_code(Errc::kChecksumMismatch));
  EXPECT_FALSE(cache.contains(victim));
  std::vector<std::byte> want(s->brickShape().byteSize());
  for (const BrickKey& key : stored_) {
    if (key == victim) continue;
    ASSERT_FALSE(reference_->readBrick(key, codecs_, want));
    std::optional<PinnedBrick> brick = cache.tryAcquire(key);
    ASSERT_TRUE(brick.has_value()) << key.toString();
    EXPECT_TRUE(
        std::equal(want.begin(), want.end(), brick->voxels().begin(), brick->voxels().end()))
        << key.toString();
  }
  // acquire reads it alone and reports it with its context, as without coalescing.
  EXPECT_EQ(cache.acquire(victim).error, Errc::kChecksumMismatch);
}

TEST_F(HttpStore, ConcurrentReadsShareABoundedPoolOfKeepAliveConnections) {
  HttpOptions o = smallTail();
  o.maxConnections = 3;
  nginx_.clearAccessLog();
  auto source = openHttpSource(nginx_.url("good.vbs"), o);
  const auto s = Store::open(source, codecs_);
  std::map<BrickKey, std::vector<std::byte>> want;
  for (const BrickKey& k : stored_) ASSERT_FALSE(reference_->readPayload(k, want[k]));
  nginx_.clearAccessLogAfter(std::size_t(source->stats().requests));  // the open's requests
  const std::uint64_t before = source->stats().requests;
  std::atomic<int> mismatches{0};
  std::vector<std::thread> threads;
  constexpr int kThreads = 8;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&, t] {
      std::vector<std::byte> got;
      for (std::size_t i = 0; i < stored_.size(); ++i) {
        const BrickKey& k = stored_[(i + std::size_t(t) * 7) % stored_.size()];
        if (s->readPayload(k, got) || got != want[k]) ++mismatches;
      }
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(mismatches, 0);
  const std::uint64_t requests = source->stats().requests - before;
  EXPECT_GE(requests, std::uint64_t(kThreads) * stored_.size() - 8);  // tail hits aside
  const auto log = nginx_.accessLog(std::size_t(requests) - 3);
  std::set<std::string> connections;
  for (const std::string& line : log) connections.insert(line.substr(line.rfind(' ') + 1));
  EXPECT_LE(connections.size(), 3u);  // at most maxConnections, each kept alive
  EXPECT_GE(log.size(), std::size_t(requests) - 3);
  std::cout << "[ info ] " << requests << " concurrent reads over " << connections.size()
            << " connections\n";
}

TEST(HttpsStore, ReadsOverTlsAndHttp2AndRejectsAnUnknownCertificate) {
  testing::TestDir dir;
  const auto www = dir.path() / "www";
  std::filesystem::create_directories(www);
  const std::string local = (www / "good.vbs").string();
  buildPhantom(local, PhantomKind::kSheppLogan);
  testing::makeSelfSignedCertificate(dir.path() / "cert.pem", dir.path() / "key.pem");
  NginxServer nginx(dir.path() / "nginx", www);
  nginx.enableTls(dir.path() / "cert.pem", dir.path() / "key.pem");
  nginx.start();
  const std::string url = nginx.url("good.vbs");
  ASSERT_TRUE(url.starts_with("https://"));

  // The system's CAs do not know the test's certificate: refused, not retried.
  testing::expectError([&] { openHttpSource(url); }, Errc::kIo, {url, "certificate"});

  HttpOptions o;
  o.caFile = (dir.path() / "cert.pem").string();
  o.tailBytes = 1024;
  o.maxConnections = 2;
  auto source = openHttpSource(url, o);
  EXPECT_EQ(source->stats().retries, 0u);
  const codec::CodecRegistry codecs = codec::CodecRegistry::withBuiltins();
  const auto remote = Store::open(source, codecs);
  const auto reference = Store::open(local, codecs);
  std::vector<std::byte> a, b;
  std::size_t stored = 0;
  for (std::uint64_t n = 0; n < reference->layout().totalBricks(); ++n) {
    if (reference->info(n).empty()) continue;
    const BrickKey key = reference->layout().keyAt(n);
    ASSERT_FALSE(reference->readPayload(key, b));
    BrickReadError err;
    ASSERT_FALSE(remote->readPayload(key, a, &err)) << err.toString();
    ASSERT_EQ(a, b) << key.toString();
    ++stored;
  }
  const auto log = nginx.accessLog(stored + 1);
  ASSERT_GT(log.size(), stored);
  for (const std::string& line : log)
    EXPECT_NE(line.find(" HTTP/2.0 206 "), std::string::npos) << line;
}

TEST_F(HttpStore, S3SigningSignsEveryRequestWithTheEnvironmentsCredentials) {
  ::setenv("VS_S3_SIGV4", "aws:amz:eu-central-1:s3", 1);
  ::setenv("VS_S3_ACCESS_KEY_ID", "AKIDVOLSTREAMTEST", 1);
  ::setenv("VS_S3_SECRET_ACCESS_KEY", "not-a-real-secret", 1);
  nginx_.clearAccessLog();
  const auto s = Store::open(nginx_.url("good.vbs"), codecs_);  // openByteSource reads the env
  HttpOptions o = HttpOptions::fromEnvironment();
  o.tailBytes = 1024;
  expectSameBricks(*openRemote("good.vbs", o));  // a signed request per brick
  const auto log = nginx_.accessLog(stored_.size() + 1);
  ASSERT_GT(log.size(), stored_.size());
  for (const std::string& line : log) {
    EXPECT_NE(line.find("AWS4-HMAC-SHA256 Credential=AKIDVOLSTREAMTEST/"), std::string::npos)
        << line;
    EXPECT_NE(line.find("/eu-central-1/s3/aws4_request"), std::string::npos) << line;
    EXPECT_EQ(line.find("not-a-real-secret"), std::string::npos) << line;
  }
  ::unsetenv("VS_S3_SECRET_ACCESS_KEY");
  ::unsetenv("AWS_SECRET_ACCESS_KEY");
  testing::expectError([&] { Store::open(nginx_.url("good.vbs"), codecs_); },
                       Errc::kInvalidArgument, {"VS_S3_SIGV4", "VS_S3_SECRET_ACCESS_KEY"});
  ::unsetenv("VS_S3_SIGV4");
  ::unsetenv("VS_S3_ACCESS_KEY_ID");
}

}  // namespace
}  // namespace volstream::brickstore
