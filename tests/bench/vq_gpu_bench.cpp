// Deferred filtering of VQ bricks (issue 10 item 4; course notes ch. 52), and
// wavelet decoding on the loader threads, per store:
//
//   vq_gpu_bench [--bricks N] [--budget-mb M] [--size S] [--views V]
//                [--tolerance PX] [--pool-fraction F] [--loaders L] STORE...
//
// For a vq store: bytes uploaded per brick (compressed pool slot against the
// decoded brick), GPU decode time per brick (a batch of decodes between
// glFinish calls, and GL timer queries) against the CPU decoder (zstd stage
// and reconstruction), and an orbit of V views rendered twice under one GPU
// budget with and without the compressed pool: distinct bricks GPU-resident,
// bricks read from the store in the second round, and whether the images
// agree. For any other store (wavelet): decode time per brick on one thread
// and the wall time per brick of a BrickCache's loader threads.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/vq.h>
#include <volstream/render/camera.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "vq_gpu_decoder.h"

namespace {

using namespace volstream;
using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

struct Args {
  std::size_t bricks = 512;
  double budgetMb = 32;
  int size = 128;
  int views = 8;
  int loaders = 2;
  double tolerance = 1;
  double poolFraction = render::GpuCacheOptions{}.vqPoolFraction;
  double plainBudgetMb = 0;  // decoded-only budget (0: the same as the pool's)
  std::vector<std::string> stores;
};

std::vector<brickstore::BrickKey> storedBricks(const brickstore::Store& store, std::uint8_t codecId,
                                               std::size_t limit) {
  std::vector<brickstore::BrickKey> keys;
  for (std::uint64_t n = 0; n < store.layout().totalBricks() && keys.size() < limit; ++n) {
    const auto key = store.layout().keyAt(n);
    const auto* info = store.find(key);
    if (info && !info->empty() && (codecId == 0 || info->codecId == codecId)) keys.push_back(key);
  }
  return keys;
}

// Bytes, CPU and GPU decode time per brick of a vq store.
void benchVqDecode(const brickstore::Store& store, const codec::CodecRegistry& codecs,
                   const Args& args) {
  using namespace volstream::render::detail;
  const std::uint8_t vqId = codecs.find("vq")->numericId;
  const codec::Codec* vq = store.decoder(vqId, codecs);
  const auto books = codec::vqCodebooks(*vq);
  const codec::BrickShape shape = store.brickShape();
  const auto keys = storedBricks(store, vqId, args.bricks);
  if (keys.empty()) return;
  std::vector<std::vector<std::byte>> payloads(keys.size());
  for (std::size_t i = 0; i < keys.size(); ++i)
    if (store.readPayload(keys[i], payloads[i])) throw std::runtime_error("read failed");
  std::uint64_t payloadBytes = 0;
  for (const auto& p : payloads) payloadBytes += p.size();

  // CPU: the whole decoder, and its entropy stage alone (what the GPU path
  // keeps on the CPU).
  std::vector<std::byte> voxels(shape.byteSize());
  auto t = Clock::now();
  for (const auto& p : payloads) (void)vq->decode(shape, p, voxels);
  const double cpuMs = msSince(t) / double(keys.size());
  t = Clock::now();
  codec::VqBrickArrays arrays;
  for (const auto& p : payloads) (void)codec::vqUnpack(*vq, shape, p, arrays);
  const double unpackMs = msSince(t) / double(keys.size());

  // GPU: every brick in a pool, decoded into the slots of a small atlas.
  if (!gpuDecodable(shape.type)) {
    fmt::print("  {} bricks: the GPU decoder does not take {} (CPU decode {:.3f} ms/brick)\n",
               keys.size(), codec::toString(shape.type), cpuMs);
    return;
  }
  const std::size_t slotBytes = kPoolSlotHeaderBytes + codec::vqBodyLayout(shape, *books).bodySize;
  VqCodebookBuffer bookBuffer(*books);
  CompressedPool pool(slotBytes, std::uint32_t(keys.size()), 1);
  std::size_t uploaded = 0;
  t = Clock::now();
  for (std::size_t i = 0; i < keys.size(); ++i) {
    (void)codec::vqUnpack(*vq, shape, payloads[i], arrays);
    uploaded += pool.upload(std::uint32_t(i), arrays);
  }
  glFinish();
  const double poolUploadMs = msSince(t) / double(keys.size());
  const std::uint32_t edge = shape.nx, grid = 4;  // 64 slots
  const GLenum internal = shape.type == codec::VoxelType::kU8    ? GL_R8
                          : shape.type == codec::VoxelType::kU16 ? GL_R16
                                                                 : GL_R16_SNORM;
  GLuint atlas = 0;
  glCreateTextures(GL_TEXTURE_3D, 1, &atlas);
  glTextureStorage3D(atlas, 1, internal, GLsizei(grid * edge), GLsizei(grid * edge),
                     GLsizei(grid * edge));
  VqGpuDecoder decoder;
  auto originOf = [&](std::size_t i) {
    const auto s = std::uint32_t(i % (grid * grid * grid));
    return std::array<std::uint32_t, 3>{s % grid * edge, s / grid % grid * edge,
                                        s / (grid * grid) * edge};
  };
  decoder.enqueue(shape.type, pool, 0, bookBuffer, atlas, originOf(0), {edge, edge, edge});
  decoder.flush();
  glFinish();  // the program is compiled
  GLuint query = 0;
  glCreateQueries(GL_TIME_ELAPSED, 1, &query);
  // One dispatch per brick (a flush after each), then all of them batched
  // (as a frame does: one flush); bricks beyond the atlas's 64 slots reuse them.
  auto timeDecodes = [&](bool batched, GLuint64& ns) {
    t = Clock::now();
    glBeginQuery(GL_TIME_ELAPSED, query);
    for (std::size_t i = 0; i < keys.size(); ++i) {
      decoder.enqueue(shape.type, pool, std::uint32_t(i), bookBuffer, atlas, originOf(i),
                      {edge, edge, edge});
      if (!batched) decoder.flush();
    }
    decoder.flush();
    glEndQuery(GL_TIME_ELAPSED);
    glFinish();
    glGetQueryObjectui64v(query, GL_QUERY_RESULT, &ns);
    return msSince(t) / double(keys.size());
  };
  GLuint64 ns = 0, batchedNs = 0;
  const double gpuMs = timeDecodes(false, ns);
  const double batchedMs = timeDecodes(true, batchedNs);
  // Decoded-only: the CPU decode's voxels uploaded into the same slots.
  t = Clock::now();
  for (std::size_t i = 0; i < keys.size(); ++i) {
    (void)vq->decode(shape, payloads[i], voxels);
    const auto o = originOf(i);
    glTextureSubImage3D(atlas, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                        GLsizei(edge), GLsizei(edge), GL_RED,
                        shape.type == codec::VoxelType::kU8    ? GL_UNSIGNED_BYTE
                        : shape.type == codec::VoxelType::kU16 ? GL_UNSIGNED_SHORT
                                                               : GL_SHORT,
                        voxels.data());
  }
  glFinish();
  const double decodedPathMs = msSince(t) / double(keys.size());
  glDeleteQueries(1, &query);
  glDeleteTextures(1, &atlas);
  const double perBrick = double(uploaded) / double(keys.size());
  fmt::print(
      "  {} vq bricks of {}: payload {:.0f} B/brick; uploaded per brick: compressed {:.0f} B, "
      "decoded {} B ({:.1f}x less)\n",
      keys.size(), shape.toString(), double(payloadBytes) / double(keys.size()), perBrick,
      shape.byteSize(), double(shape.byteSize()) / perBrick);
  fmt::print(
      "  decode per brick: GPU {:.3f} ms one dispatch each, {:.3f} ms batched (glFinish-timed; "
      "timer query {:.3f} / {:.3f} ms), CPU {:.3f} ms (of it the zstd stage the GPU path keeps: "
      "{:.3f} ms); pool upload {:.3f} ms; CPU decode + decoded upload {:.3f} ms\n",
      gpuMs, batchedMs, double(ns) / 1e6 / double(keys.size()),
      double(batchedNs) / 1e6 / double(keys.size()), cpuMs, unpackMs, poolUploadMs, decodedPathMs);
}

// An orbit rendered twice under one budget, with and without the pool.
void benchResidency(const std::shared_ptr<const brickstore::Store>& store,
                    const codec::CodecRegistry& codecs, render::GlContext& context,
                    const Args& args) {
  const render::TransferFunction tf = *render::TransferFunctionPresets::builtin().find("grayscale");
  render::RenderSettings s;
  s.width = s.height = args.size;
  s.lodTolerancePx = args.tolerance;
  s.errorBudget = -1;
  const render::Box3 box = render::worldBox(store->header());
  struct Result {
    std::uint64_t resident = 0, slots = 0, poolSlots = 0, poolBytes = 0, atlasBytes = 0;
    std::uint64_t readsSecond = 0, gpuDecodes = 0, poolHits = 0, fallbacks = 0, maxWanted = 0;
    bool complete = true;
    double ms = 0;
    std::vector<render::Image> images;
  };
  auto run = [&](bool pool) {
    render::RendererOptions o;
    o.gpuBudgetBytes = std::uint64_t(
        (pool || args.plainBudgetMb <= 0 ? args.budgetMb : args.plainBudgetMb) * 1048576.0);
    o.gpuVqDecode = pool;
    o.vqPoolFraction = args.poolFraction;
    render::Renderer r(context, store, codecs, o);
    Result res;
    for (int round = 0; round < 2; ++round) {
      const std::uint64_t before = r.cache().counters().bricksRead;
      const auto t = Clock::now();
      for (int v = 0; v < args.views; ++v) {
        render::Frame f = r.render(render::orbitCamera(box, v, args.views), tf, s);
        for (int i = 1; i < 32 && f.stats.completeness < 1.0; ++i)
          f = r.render(render::orbitCamera(box, v, args.views), tf, s);
        if (round == 1) res.images.push_back(f.image);
        res.maxWanted = std::max<std::uint64_t>(res.maxWanted, f.stats.bricksWanted);
        res.complete = res.complete && f.stats.completeness >= 1.0 && !f.stats.budgetLimited;
      }
      if (round == 1) {
        res.ms = msSince(t) / args.views;
        res.readsSecond = r.cache().counters().bricksRead - before;
      }
    }
    const render::GpuCacheCounters c = r.cache().counters();
    res.resident = pool ? c.gpuResidentBricks : c.residentSlots;
    res.slots = c.slotCount;
    res.poolSlots = c.poolSlots;
    res.poolBytes = c.poolBytes;
    res.atlasBytes = c.atlasBytes;
    res.gpuDecodes = c.gpuDecodes;
    res.poolHits = c.poolHits;
    res.fallbacks = c.vqCpuFallbacks;
    return res;
  };
  const Result plain = run(false), pooled = run(true);
  double maxDiff = 0;
  for (std::size_t i = 0; i < plain.images.size(); ++i)
    maxDiff = std::max(maxDiff, render::compareImages(plain.images[i], pooled.images[i]).maxError);
  fmt::print(
      "  orbit of {} views at {}^2 (LOD tolerance {} px; at most {} bricks per view, {}), budget "
      "{:.1f} MiB, second round:\n"
      "    decoded-only: {} slots ({:.1f} MiB), {} bricks GPU-resident, {} bricks read, {:.1f} "
      "ms/view\n"
      "    with pool:    {} slots ({:.1f} MiB) + pool {} slots ({:.1f} MiB incl. codebooks; "
      "{:.2f}x the decoded-only slots), {} bricks GPU-resident ({:.2f}x), {} bricks read, {:.1f} "
      "ms/view; GPU decodes {} ({} from "
      "the pool), CPU fallbacks {}; max pixel difference {:.2g}\n",
      args.views, args.size, args.tolerance, std::max(plain.maxWanted, pooled.maxWanted),
      plain.complete && pooled.complete ? "every view complete and uncapped"
                                        : "some view capped by the budget or incomplete",
      args.budgetMb, plain.slots, double(plain.atlasBytes) / 1048576.0, plain.resident,
      plain.readsSecond, plain.ms, pooled.slots, double(pooled.atlasBytes) / 1048576.0,
      pooled.poolSlots, double(pooled.poolBytes) / 1048576.0,
      double(pooled.poolSlots) / double(std::max<std::uint64_t>(1, plain.slots)), pooled.resident,
      double(pooled.resident) / double(std::max<std::uint64_t>(1, plain.resident)),
      pooled.readsSecond, pooled.ms, pooled.gpuDecodes, pooled.poolHits, pooled.fallbacks, maxDiff);
}

// Decode time per brick of a non-vq store on one thread and on loader threads.
void benchLoaderDecode(const std::shared_ptr<const brickstore::Store>& store,
                       const codec::CodecRegistry& codecs, const Args& args) {
  const auto keys = storedBricks(*store, 0, args.bricks);
  if (keys.empty()) return;
  const codec::BrickShape shape = store->brickShape();
  std::vector<std::vector<std::byte>> payloads(keys.size());
  for (std::size_t i = 0; i < keys.size(); ++i)
    if (store->readPayload(keys[i], payloads[i])) throw std::runtime_error("read failed");
  std::vector<std::byte> voxels(shape.byteSize());
  auto t = Clock::now();
  for (std::size_t i = 0; i < keys.size(); ++i) {
    const codec::Codec* c = store->decoder(store->find(keys[i])->codecId, codecs);
    (void)c->decode(shape, payloads[i], voxels);
  }
  const double decodeMs = msSince(t) / double(keys.size());
  // The loader threads: a CPU cache that holds them all, prefetching every brick.
  brickstore::BrickCache cache(store, codecs, std::uint64_t(keys.size() + 1) * shape.byteSize(),
                               args.loaders);
  std::vector<brickstore::PrefetchRequest> requests;
  for (const auto& k : keys) requests.push_back({k, 1.0f});
  t = Clock::now();
  cache.prefetch(1, std::move(requests));
  while (cache.counters().prefetchLoads + cache.counters().loadErrors < keys.size())
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  const double loaderMs = msSince(t) / double(keys.size());
  fmt::print(
      "  {} bricks of {}: decode {:.3f} ms/brick on one thread (payload in memory); {} loader "
      "threads (read + decode, off the render thread): {:.3f} ms/brick wall, {:.3f} ms/brick per "
      "thread\n",
      keys.size(), shape.toString(), decodeMs, args.loaders, loaderMs, loaderMs * args.loaders);
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    if (a == "--bricks")
      args.bricks = std::stoul(next());
    else if (a == "--budget-mb")
      args.budgetMb = std::stod(next());
    else if (a == "--size")
      args.size = std::stoi(next());
    else if (a == "--views")
      args.views = std::stoi(next());
    else if (a == "--tolerance")
      args.tolerance = std::stod(next());
    else if (a == "--plain-budget-mb")
      args.plainBudgetMb = std::stod(next());
    else if (a == "--pool-fraction")
      args.poolFraction = std::stod(next());
    else if (a == "--loaders")
      args.loaders = std::stoi(next());
    else if (a.starts_with("-")) {
      std::fprintf(stderr,
                   "usage: vq_gpu_bench [--bricks N] [--budget-mb M] [--size S] [--views V] "
                   "[--tolerance PX] [--pool-fraction F] [--loaders L] STORE...\n");
      return 2;
    } else
      args.stores.push_back(a);
  }
  try {
    const codec::CodecRegistry codecs = codec::CodecRegistry::withBuiltins();
    render::GlContext context;
    context.makeCurrent();
    fmt::print("GL {} | {}\n", context.renderer(), context.version());
    for (const std::string& path : args.stores) {
      auto store = brickstore::Store::open(path, codecs);
      fmt::print("{}: {} {}, brick {} apron {}\n", path, store->header().dims.toString(),
                 codec::toString(store->header().type), store->layout().brickSize(),
                 store->layout().apron());
      const auto* vqEntry = codecs.find("vq");
      if (!store->codecState(vqEntry->numericId).empty()) {
        benchVqDecode(*store, codecs, args);
        benchResidency(store, codecs, context, args);
      } else {
        benchLoaderDecode(store, codecs, args);
      }
    }
    fmt::print("vq_gpu_bench: {} stores\n", args.stores.size());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vq_gpu_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
