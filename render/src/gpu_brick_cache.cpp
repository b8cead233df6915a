#include <volstream/render/gpu_brick_cache.h>

#include "gl_program.h"
#include "gpu_brick_cache_impl.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cstring>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <volstream/codec/check.h>
#include <volstream/codec/vq.h>
#include <volstream/render/brick_gradients.h>
#include <volstream/render/errc.h>

namespace volstream::render {

using brickstore::BrickKey;
using detail::Atlas;
using detail::AtlasShape;
using detail::StoreEntry;
using detail::TexelFormat;

std::string GpuCacheCounters::toString() const {
  return fmt::format(
      "atlases {}, resident {}/{} slots ({:.1f} MiB), hits {} misses {} uploads {} evictions {}; "
      "cpu {}",
      atlases, residentSlots, slotCount, double(atlasBytes) / 1048576.0, hits, misses, uploads,
      evictions, cpu.toString());
}

namespace {

// The voxel atlas's format. `packedGradients`: u8 value and its gradient
// direction in one RGBA8 texel (see GpuCacheOptions::precomputedGradients).
TexelFormat texelFormat(codec::VoxelType type, bool halfFloat, bool packedGradients) {
  switch (type) {
    case codec::VoxelType::kU8:
      if (packedGradients) return {GL_RGBA8, GL_RGBA, GL_UNSIGNED_BYTE, 255.0, 4, 4};
      return {GL_R8, GL_RED, GL_UNSIGNED_BYTE, 255.0, 1, 1};
    case codec::VoxelType::kU16:
      return {GL_R16, GL_RED, GL_UNSIGNED_SHORT, 65535.0, 2, 2};
    // SNORM maps -32768 and -32767 both to -1: one value of 65536 is off by one.
    case codec::VoxelType::kI16:
      return {GL_R16_SNORM, GL_RED, GL_SHORT, 32767.0, 2, 2};
    case codec::VoxelType::kF32:  // R16F: converted on upload (11-bit mantissa, max 65504)
      if (halfFloat) return {GL_R16F, GL_RED, GL_FLOAT, 1.0, 2, 4};
      return {GL_R32F, GL_RED, GL_FLOAT, 1.0, 4, 4};
  }
  return {GL_R8, GL_RED, GL_UNSIGNED_BYTE, 255.0, 1, 1};
}

// An atlas of `shape` without textures: its format and slot sizes.
std::unique_ptr<Atlas> describeAtlas(const AtlasShape& shape, const GpuCacheOptions& options) {
  auto atlas = std::make_unique<Atlas>();
  atlas->shape = shape;
  atlas->packedGradients = options.precomputedGradients && shape.type == codec::VoxelType::kU8;
  atlas->texel = texelFormat(shape.type, options.halfFloatAtlas, atlas->packedGradients);
  // Pre-computed gradients of other types: 4 more bytes per voxel in a second atlas.
  const std::size_t voxels = std::size_t(shape.edge) * shape.edge * shape.edge;
  const bool gradientAtlas = options.precomputedGradients && !atlas->packedGradients;
  atlas->brickBytes = voxels * codec::bytesPerVoxel(shape.type);
  atlas->slotBytes = voxels * (atlas->texel.gpuBytes + (gradientAtlas ? 4 : 0));
  atlas->uploadUnitBytes = voxels * (atlas->texel.uploadBytes + (gradientAtlas ? 4 : 0));
  atlas->subBlocks = subBlockGrid(shape.brickSize);
  return atlas;
}

std::string describeShape(const AtlasShape& shape) {
  return fmt::format("{}^3 {} (brick {})", shape.edge, codec::toString(shape.type),
                     shape.brickSize);
}

}  // namespace

GpuBrickCache::Impl::Impl(GlContext& ctx, const codec::CodecRegistry& c, const GpuCacheOptions& o)
    : context(ctx), codecs(c), options(o) {
  const std::string& glRenderer = context.renderer();
  softwareGl = glRenderer.find("llvmpipe") != std::string::npos ||
               glRenderer.find("softpipe") != std::string::npos;
  pboWanted = options.pboUploads.value_or(!softwareGl);
  // Budgets the GPU cannot hold are refused before anything is allocated.
  const GlLimits& limits = context.limits();
  const auto checkBudget = [&](std::uint64_t bytes, std::string_view what) {
    if (limits.gpuMemoryBytes > 0 && bytes > limits.gpuMemoryBytes)
      throw Error(Errc::kOverLimit,
                  fmt::format("{} of {:.0f} MiB is over the GPU's {:.0f} MiB ({})", what,
                              double(bytes) / 1048576.0, double(limits.gpuMemoryBytes) / 1048576.0,
                              limits.gpuMemorySource));
  };
  checkBudget(options.gpuBudgetBytes, "GPU budget");
  checkBudget(options.uploadBytesPerFrame, "upload budget per frame");
  glCreateVertexArrays(1, &vao);
}

GpuBrickCache::Impl::~Impl() {
  // The loaders stop before anything they use goes (their callback uses us).
  for (auto& entry : stores) entry->cpuCache.reset();
  waitForPbo();
  if (pbo) {
    glUnmapNamedBuffer(pbo);
    glDeleteBuffers(1, &pbo);
  }
  for (auto& atlas : atlases) releaseAtlas(*atlas);
  glDeleteVertexArrays(1, &vao);
  for (const auto& [key, p] : programs) glDeleteProgram(p);
}

StoreEntry& GpuBrickCache::Impl::storeEntry(StoreId id) const {
  VS_CHECK_LT(id, stores.size());
  return *stores[id];
}

StoreId GpuBrickCache::Impl::addStore(std::shared_ptr<const brickstore::Store> store) {
  VS_CHECK(store != nullptr);
  for (std::size_t id = 0; id < stores.size(); ++id)
    if (stores[id]->store == store) return StoreId(id);
  const auto& layout = store->layout();
  const AtlasShape shape{store->header().type, layout.storedEdge(), layout.brickSize()};
  // Deferred filtering: a store with vq bricks that the GPU decodes exactly.
  const codec::Codec* vqCodec = nullptr;
  std::uint8_t vqCodecId = 0;
  std::optional<codec::VqCodebooks> vqBooks;
  if (const auto* vqEntry = codecs.find("vq");
      vqEntry && !store->codecState(vqEntry->numericId).empty()) {
    vqCodecId = vqEntry->numericId;
    vqCodec = store->decoder(vqCodecId, codecs);
    if (vqCodec) vqBooks = codec::vqCodebooks(*vqCodec);
  }
  // The shader decodes a payload into a whole slot: a payload without its
  // apron (ApronCoding::kRebuilt) is decoded on the CPU, which rebuilds it.
  const bool wantsPool = options.gpuVqDecode.value_or(true) && vqBooks &&
                         detail::gpuDecodable(shape.type) && !options.precomputedGradients &&
                         store->header().apronCoding == brickstore::ApronCoding::kStored;
  const std::size_t poolSlotBytes =
      wantsPool ? detail::kPoolSlotHeaderBytes +
                      codec::vqBodyLayout(store->brickShape(), *vqBooks).bodySize
                : 0;
  std::unique_ptr<detail::VqCodebookBuffer> books;
  if (wantsPool) books = std::make_unique<detail::VqCodebookBuffer>(*vqBooks);
  auto found = std::find_if(atlases.begin(), atlases.end(),
                            [&](const auto& a) { return a->shape == shape; });
  std::size_t atlasIndex = std::size_t(found - atlases.begin());
  const bool existingAtlas = found != atlases.end();
  if (found == atlases.end()) {
    // A new shape: every shape gets an equal share of the budget. Check all
    // shares before changing anything.
    std::unique_ptr<Atlas> fresh = describeAtlas(shape, options);
    if (books) {
      fresh->poolWanted = true;
      fresh->poolSlotBytes = poolSlotBytes;
      fresh->poolCodebookBytes = books->bytes();
    }
    const std::uint64_t share = options.gpuBudgetBytes / (atlases.size() + 1);
    if (share < fresh->slotBytes)
      throw Error(Errc::kInvalidArgument,
                  fmt::format("GPU budget of {} bytes ({} bytes for each of {} atlas shapes) "
                              "holds no brick of {} bytes ({})",
                              options.gpuBudgetBytes, share, atlases.size() + 1, fresh->slotBytes,
                              describeShape(fresh->shape)));
    for (const auto& a : atlases)
      if (share < a->slotBytes)
        throw Error(
            Errc::kInvalidArgument,
            fmt::format("adding a store of a new atlas shape ({}) leaves {} bytes for "
                        "{}, whose brick needs {} bytes",
                        describeShape(shape), share, describeShape(a->shape), a->slotBytes));
    for (auto& a : atlases) {
      // Re-partitioned: the old atlas's bricks are dropped (they load again).
      const PageTableCounters c = a->pageTable.counters();
      retired.hits += c.hits;
      retired.misses += c.misses;
      retired.uploads += c.uploads;
      retired.evictions += c.evictions;
      releaseAtlas(*a);
      allocateAtlas(*a, share);
    }
    allocateAtlas(*fresh, share);
    atlases.push_back(std::move(fresh));
    atlasIndex = atlases.size() - 1;
    ensurePbo();  // large enough for the new shape's uploads
  }
  if (existingAtlas && books) {
    // An atlas that exists: its pool (decided by its first store) takes this
    // store's bricks if they fit its slots, and is re-created to count the
    // codebooks (its bricks load again on demand).
    Atlas& a = *atlases[atlasIndex];
    if (a.poolWanted && poolSlotBytes <= a.poolSlotBytes) {
      a.poolCodebookBytes += books->bytes();
      allocatePool(a);
    }
    if (!a.pool || poolSlotBytes > a.poolSlotBytes) books.reset();
  }
  if (books && !atlases[atlasIndex]->pool) books.reset();  // the share held no pool
  auto entry = std::make_unique<StoreEntry>();
  entry->store = store;
  entry->vqCodec = vqCodec;
  entry->vqCodecId = vqCodecId;
  entry->vqBooks = std::move(books);
  if (entry->vqBooks) entry->vqLayout = codec::vqBodyLayout(store->brickShape(), *vqBooks);
  entry->selector = std::make_unique<LodSelector>(*store);
  entry->shape = shape;
  entry->atlas = atlasIndex;
  if (options.cpuCacheBytes > 0) {
    entry->cpuCache = std::make_unique<brickstore::BrickCache>(
        store, codecs,
        std::max<std::uint64_t>(options.cpuCacheBytes, store->brickShape().byteSize()),
        std::max(1, options.loaderThreads));
    entry->cpuCache->setLoadCallback([this](const BrickKey&, std::error_code) { notifyArrived(); });
  }
  stores.push_back(std::move(entry));
  resplitCpuBudget();
  scratch.resize(std::max(scratch.size(), store->brickShape().byteSize()));
  return StoreId(stores.size() - 1);
}

void GpuBrickCache::Impl::resplitCpuBudget() {
  if (options.cpuCacheBytes == 0) return;
  const std::uint64_t share = options.cpuCacheBytes / stores.size();
  for (auto& entry : stores)
    entry->cpuCache->setBudgetBytes(
        std::max<std::uint64_t>(share, entry->store->brickShape().byteSize()));
}

namespace {

// A near-cubic grid of whole slots, at most `perAxis` along each axis, whose
// product never exceeds `wanted`.
std::array<std::uint64_t, 3> slotGridFor(std::uint64_t wanted, std::uint64_t perAxis) {
  std::uint64_t nx = 1;
  while ((nx + 1) * (nx + 1) * (nx + 1) <= wanted) ++nx;
  nx = std::min(nx, perAxis);
  std::uint64_t ny = 1;
  while (nx * (ny + 1) * (ny + 1) <= wanted) ++ny;
  ny = std::min(ny, perAxis);
  const std::uint64_t nz = std::min(perAxis, std::max<std::uint64_t>(1, wanted / (nx * ny)));
  return {nx, ny, nz};
}

// Whether the GL can hold a 3D texture of this size and format (the proxy
// target: asks the implementation without allocating or raising an error).
bool glCanHold3d(const detail::TexelFormat& texel, std::uint64_t w, std::uint64_t h,
                 std::uint64_t d) {
  glTexImage3D(GL_PROXY_TEXTURE_3D, 0, GLint(texel.internal), GLsizei(w), GLsizei(h), GLsizei(d), 0,
               texel.format, texel.type, nullptr);
  GLint width = 0;
  glGetTexLevelParameteriv(GL_PROXY_TEXTURE_3D, 0, GL_TEXTURE_WIDTH, &width);
  return width != 0;
}

// The second atlas of pre-computed gradients (non-u8 stores).
const detail::TexelFormat kGradientTexel{GL_RGBA8_SNORM, GL_RGBA, GL_BYTE, 1.0, 4, 4};

// A linear-filtered, edge-clamped 3D texture of `texels`; 0 when the GL runs
// out of memory for it.
GLuint createAtlasTexture(const detail::TexelFormat& texel,
                          const std::array<std::uint64_t, 3>& texels) {
  // Earlier errors cleared (bounded: a lost context reports one forever).
  for (int i = 0; i < 16 && glGetError() != GL_NO_ERROR; ++i) {
  }
  GLuint texture = 0;
  glCreateTextures(GL_TEXTURE_3D, 1, &texture);
  glTextureStorage3D(texture, 1, texel.internal, GLsizei(texels[0]), GLsizei(texels[1]),
                     GLsizei(texels[2]));
  if (glGetError() == GL_OUT_OF_MEMORY) {
    glDeleteTextures(1, &texture);
    return 0;
  }
  glTextureParameteri(texture, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTextureParameteri(texture, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  // Mirror-clamp, not clamp, to the edge: the same texels for every position
  // a sample reads (inside [0, 1], where a footprint's texel -1 mirrors to
  // texel 0, as clamping gives), and free on a GPU. On llvmpipe it keeps 8-bit
  // formats off the AoS sampling path, which filters with 8-bit weights and
  // was 1.11x slower than the float path (ch2better, 512^2).
  for (GLenum wrap : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTextureParameteri(texture, wrap, GL_MIRROR_CLAMP_TO_EDGE);
  return texture;
}

}  // namespace

bool GpuBrickCache::Impl::growAtlas(Atlas& atlas) {
  const std::uint32_t depth = atlas.slotGrid[2];
  if (depth >= atlas.capacityGrid[2]) return false;
  const std::uint32_t grown = std::min(atlas.capacityGrid[2], 2 * depth);
  const std::uint64_t edge = atlas.shape.edge;
  const std::array<std::uint64_t, 3> texels{atlas.slotGrid[0] * edge, atlas.slotGrid[1] * edge,
                                            grown * edge};
  // Queued vq decodes write into the old texture: they run before it is copied.
  vqDecoder.flush();
  // A bigger texture, the old one's bricks copied into it on the GPU.
  const auto regrow = [&](GLuint old, const detail::TexelFormat& texel) -> GLuint {
    const GLuint texture = createAtlasTexture(texel, texels);
    if (texture)
      glCopyImageSubData(old, GL_TEXTURE_3D, 0, 0, 0, 0, texture, GL_TEXTURE_3D, 0, 0, 0, 0,
                         GLsizei(texels[0]), GLsizei(texels[1]), GLsizei(depth * edge));
    return texture;
  };
  const bool gradients = atlas.gradients != 0;
  const GLuint texture = regrow(atlas.texture, atlas.texel);
  const GLuint gradientTexture = texture && gradients ? regrow(atlas.gradients, kGradientTexel) : 0;
  if (!texture || (gradients && !gradientTexture)) {
    if (texture) glDeleteTextures(1, &texture);
    atlas.capacityGrid[2] = depth;  // what the GL holds
    spdlog::warn("GPU brick atlas of {}: the GL cannot grow it past {} slots",
                 describeShape(atlas.shape), atlas.pageTable.slotCount());
    return false;
  }
  glDeleteTextures(1, &atlas.texture);
  atlas.texture = texture;
  if (gradients) {
    glDeleteTextures(1, &atlas.gradients);
    atlas.gradients = gradientTexture;
  }
  atlas.slotGrid[2] = grown;
  const std::uint32_t slots = atlas.slotGrid[0] * atlas.slotGrid[1] * grown;
  atlas.pageTable.grow(slots);
  atlas.slotRanges.resize(std::size_t(slots) * atlas.subBlocks.count(), {0.0f, -1.0f});
  atlas.slotVariation.resize(std::size_t(slots) * atlas.subBlocks.count(), 0.0f);
  atlas.slotUpload.resize(slots, 0);
  atlas.epoch = nextEpoch++;  // views size their per-slot state again
  spdlog::info("GPU brick atlas of {}: grown to {} of {} slots", describeShape(atlas.shape), slots,
               atlas.capacitySlots());
  return true;
}

std::optional<PageTable::Insertion> GpuBrickCache::Impl::insertSlot(Atlas& atlas,
                                                                    const PageKey& page) {
  if (atlas.pageTable.freeCount() == 0) growAtlas(atlas);
  return atlas.pageTable.insert(page);
}

void GpuBrickCache::Impl::allocateAtlas(Atlas& atlas, std::uint64_t budget) {
  const std::uint32_t edge = atlas.shape.edge;
  atlas.poolBudget = 0;
  if (atlas.poolWanted) {
    // Deferred filtering: the pool's part of the share, when both parts hold
    // at least one brick (else the atlas gets the whole share).
    const double fraction = std::clamp(options.vqPoolFraction, 0.0, 1.0);
    const auto poolBudget = std::uint64_t(double(budget) * fraction);
    if (budget - poolBudget >= atlas.slotBytes &&
        poolBudget >= atlas.poolCodebookBytes + atlas.poolSlotBytes) {
      atlas.poolBudget = poolBudget;
      budget -= poolBudget;
    }
  }
  const std::uint64_t budgetSlots = budget / atlas.slotBytes;
  VS_CHECK_GE(budgetSlots, 1u);
  const std::uint64_t perAxis = std::clamp<std::uint64_t>(
      std::uint64_t(context.limits().max3dTextureSize) / edge, 1, detail::kMaxSlotsPerAxis);
  // The budget's grid, halved while the GL cannot hold it (the proxy says
  // so, or the allocation runs out of memory) down to one slot. A growing
  // atlas allocates one layer of it (growAtlas adds the others on demand).
  const bool gradients = options.precomputedGradients && !atlas.packedGradients;
  const auto allocate = [&](GLuint& texture, const detail::TexelFormat& texel,
                            const std::array<std::uint64_t, 3>& capacity,
                            const std::array<std::uint64_t, 3>& g) {
    if (!glCanHold3d(texel, capacity[0] * edge, capacity[1] * edge, capacity[2] * edge))
      return false;
    texture = createAtlasTexture(texel, {g[0] * edge, g[1] * edge, g[2] * edge});
    return texture != 0;
  };
  const std::array<std::uint64_t, 3> budgetGrid = slotGridFor(budgetSlots, perAxis);
  std::array<std::uint64_t, 3> grid = budgetGrid, first = grid;
  while (true) {
    first = options.growAtlas ? std::array<std::uint64_t, 3>{grid[0], grid[1], 1} : grid;
    if (allocate(atlas.texture, atlas.texel, grid, first)) {
      if (!gradients || allocate(atlas.gradients, kGradientTexel, grid, first)) break;
      releaseAtlas(atlas);
    }
    const std::uint64_t slots = grid[0] * grid[1] * grid[2];
    if (slots == 1)
      throw Error(Errc::kOverLimit,
                  fmt::format("the GL cannot allocate even a one-slot brick atlas of {}",
                              describeShape(atlas.shape)));
    grid = slotGridFor(slots / 2, perAxis);
  }
  const auto [nx, ny, nz] = grid;
  const std::uint64_t budgetGridSlots = budgetGrid[0] * budgetGrid[1] * budgetGrid[2];
  if (nx * ny * nz < budgetGridSlots)
    spdlog::warn(
        "GPU brick atlas: the GL cannot hold {} slots ({:.1f} MiB) of {}; using {} slots "
        "({:.1f} MiB)",
        budgetGridSlots, double(budgetGridSlots * atlas.slotBytes) / 1048576.0,
        describeShape(atlas.shape), nx * ny * nz,
        double(nx * ny * nz * atlas.slotBytes) / 1048576.0);
  atlas.capacityGrid = {std::uint32_t(nx), std::uint32_t(ny), std::uint32_t(nz)};
  atlas.slotGrid = {std::uint32_t(nx), std::uint32_t(ny), std::uint32_t(first[2])};
  atlas.pageTable = PageTable(atlas.slotGrid[0] * atlas.slotGrid[1] * atlas.slotGrid[2]);
  atlas.epoch = nextEpoch++;
  const std::uint32_t slots = atlas.pageTable.slotCount();
  atlas.slotRanges.assign(std::size_t(slots) * atlas.subBlocks.count(), {0.0f, -1.0f});
  atlas.slotVariation.assign(std::size_t(slots) * atlas.subBlocks.count(), 0.0f);
  atlas.slotUpload.assign(slots, 0);
  spdlog::info(
      "GPU brick atlas: {} slots ({}x{}x{}) of {}, {:.1f} MiB of a {:.1f} MiB share; {} "
      "allocated",
      atlas.capacitySlots(), nx, ny, nz, describeShape(atlas.shape),
      double(atlas.bytes()) / 1048576.0, double(budget) / 1048576.0, slots);
  allocatePool(atlas);
}

void GpuBrickCache::Impl::allocatePool(Atlas& atlas) {
  vqDecoder.flush();  // queued decodes may read the old pool
  atlas.pool.reset();
  if (!atlas.poolWanted || atlas.poolSlotBytes == 0 ||
      atlas.poolBudget < atlas.poolCodebookBytes + atlas.poolSlotBytes)
    return;
  const std::uint64_t slots = std::min<std::uint64_t>(
      (atlas.poolBudget - atlas.poolCodebookBytes) / atlas.poolSlotBytes, 1u << 30);
  atlas.pool = std::make_unique<detail::CompressedPool>(atlas.poolSlotBytes, std::uint32_t(slots),
                                                        atlas.subBlocks.count());
  spdlog::info(
      "GPU compressed pool (deferred filtering) of {}: {} slots of {} bytes + {:.1f} MiB "
      "codebooks, {:.1f} MiB",
      describeShape(atlas.shape), slots, atlas.poolSlotBytes,
      double(atlas.poolCodebookBytes) / 1048576.0,
      double(atlas.pool->bytes() + atlas.poolCodebookBytes) / 1048576.0);
}

void GpuBrickCache::Impl::releaseAtlas(Atlas& atlas) {
  vqDecoder.flush();  // queued decodes may write into its texture
  atlas.pool.reset();
  const GLuint textures[] = {atlas.texture, atlas.gradients};
  glDeleteTextures(2, textures);
  atlas.texture = atlas.gradients = 0;
}

void GpuBrickCache::Impl::ensurePbo() {
  if (!pboWanted) return;
  std::size_t unit = 0;
  for (const auto& a : atlases) unit = std::max(unit, a->uploadUnitBytes);
  if (unit == 0) return;
  const std::size_t bytes = std::max<std::size_t>(
      2 * unit, std::min<std::uint64_t>(options.uploadBytesPerFrame, 64u << 20) / unit * unit);
  if (bytes <= pboBytes) return;
  waitForPbo();
  if (pbo) {
    glUnmapNamedBuffer(pbo);
    glDeleteBuffers(1, &pbo);
  }
  pboBytes = bytes;
  pboOffset = 0;
  glCreateBuffers(1, &pbo);
  const GLbitfield flags = GL_MAP_WRITE_BIT | GL_MAP_PERSISTENT_BIT | GL_MAP_COHERENT_BIT;
  glNamedBufferStorage(pbo, GLsizeiptr(pboBytes), nullptr, flags);
  pboMap = static_cast<std::byte*>(glMapNamedBufferRange(pbo, 0, GLsizeiptr(pboBytes), flags));
  if (!pboMap)
    throw Error(Errc::kGlError, fmt::format("cannot map a {} byte pixel-unpack buffer", pboBytes));
}

GLuint GpuBrickCache::Impl::variant(CasterFeatures f, const Atlas& atlas, RayCaster caster) {
  const bool nan = atlas.shape.type == codec::VoxelType::kF32;
  const bool compute = caster == RayCaster::kCompute;
  const int gradients = atlas.packedGradients ? 2 : options.precomputedGradients ? 1 : 0;
  f.preintegration = f.preintegration && f.mode == RenderMode::kDvr;
  f.adaptive = f.adaptive && f.mode == RenderMode::kDvr;
  const int key = (f.jitter ? 4096 : 0) + (f.adaptive ? 2048 : 0) + (f.preintegration ? 1024 : 0) +
                  int(f.mode) * 32 + gradients * 8 + (f.shading ? 4 : 0) + (nan ? 2 : 0) +
                  (compute ? 1 : 0);
  if (const auto it = programs.find(key); it != programs.end()) return it->second;
  const std::string prelude = fmt::format(
      "#version 450 core\n#define VS_MODE {}\n#define VS_SHADING {}\n"
      "#define VS_NAN_VOXELS {}\n#define VS_GRADIENTS {}\n#define VS_PREINTEGRATION {}\n"
      "#define VS_ADAPTIVE {}\n#define VS_JITTER {}\n#line 1\n",
      int(f.mode), f.shading ? 1 : 0, nan ? 1 : 0, gradients, f.preintegration ? 1 : 0,
      f.adaptive ? 1 : 0, f.jitter ? 1 : 0);
  const std::string body = prelude + std::string(detail::embeddedShader("raycast.glsl"));
  const std::string name =
      fmt::format("raycast ({}{}{}{}{}, {})", toString(f.mode), f.shading ? ", shaded" : "",
                  f.preintegration ? ", pre-integrated" : "", f.adaptive ? ", adaptive" : "",
                  f.jitter ? ", jittered" : "", compute ? "compute" : "fragment");
  GLuint p = 0;
  if (compute) {
    p = detail::buildProgram(name,
                             {{"raycast.glsl + raycast.comp.glsl", GL_COMPUTE_SHADER,
                               body + std::string(detail::embeddedShader("raycast.comp.glsl"))}});
  } else {
    p = detail::buildProgram(name,
                             {{"fullscreen.vert.glsl", GL_VERTEX_SHADER,
                               std::string(detail::embeddedShader("fullscreen.vert.glsl"))},
                              {"raycast.glsl + raycast.frag.glsl", GL_FRAGMENT_SHADER,
                               body + std::string(detail::embeddedShader("raycast.frag.glsl"))}});
  }
  programs.emplace(key, p);
  return p;
}

void GpuBrickCache::Impl::markFailed(StoreEntry& entry, const BrickKey& key, std::error_code ec,
                                     FrameStats& stats) {
  entry.failed.insert(key);
  ++stats.loadErrors;
  ++entry.totalLoadErrors;
  spdlog::warn(
      "{}: brick {} unreadable ({}, failure {} of this store); its ancestor is drawn "
      "instead until a retry succeeds",
      entry.store->path(), key.toString(), ec.message(), entry.totalLoadErrors);
}

void GpuBrickCache::Impl::uploadBrick(const StoreEntry& entry, Atlas& atlas, std::uint32_t slot,
                                      std::span<const std::byte> voxels, FrameStats& stats) {
  const auto start = std::chrono::steady_clock::now();
  const auto& header = entry.store->header();
  const std::uint32_t edge = atlas.shape.edge;
  const auto o = atlas.slotOrigin(slot);
  std::span<const std::byte> payload = voxels;
  if (atlas.packedGradients) {
    // R: the voxel; G, B, A: its gradient direction, [-127, 127] + 128.
    brickGradients(voxels, header.type, edge, header.spacing, gradientScratch);
    packScratch.resize(4 * voxels.size());
    for (std::size_t i = 0; i < voxels.size(); ++i) {
      packScratch[4 * i] = voxels[i];
      for (int a = 0; a < 3; ++a)
        packScratch[4 * i + 1 + std::size_t(a)] =
            std::byte(std::uint8_t(int(gradientScratch[4 * i + std::size_t(a)]) + 128));
    }
    payload = packScratch;
  }
  const void* source = payload.data();
  if (pboMap) {
    if (pboOffset + payload.size() > pboBytes) {
      // The ring is full within this frame: wait until the GPU has consumed it.
      waitForPbo();
      pboFence = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);
      waitForPbo();
      pboOffset = 0;
    }
    if (pboOffset == 0) waitForPbo();  // the previous frame's uploads
    std::memcpy(pboMap + pboOffset, payload.data(), payload.size());
    glBindBuffer(GL_PIXEL_UNPACK_BUFFER, pbo);
    source = reinterpret_cast<const void*>(std::uintptr_t(pboOffset));
    pboOffset += payload.size();
  }
  glTextureSubImage3D(atlas.texture, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                      GLsizei(edge), GLsizei(edge), atlas.texel.format, atlas.texel.type, source);
  if (pboMap) glBindBuffer(GL_PIXEL_UNPACK_BUFFER, 0);
  if (atlas.gradients) {
    brickGradients(voxels, header.type, edge, header.spacing, gradientScratch);
    glTextureSubImage3D(atlas.gradients, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                        GLsizei(edge), GLsizei(edge), GL_RGBA, GL_BYTE, gradientScratch.data());
  }
  stats.uploadMs +=
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  brickMetadata(entry, atlas, voxels);
  std::copy(rangeScratch.begin(), rangeScratch.end(),
            atlas.slotRanges.begin() + std::ptrdiff_t(slot) * atlas.subBlocks.count());
  std::copy(variationScratch.begin(), variationScratch.end(),
            atlas.slotVariation.begin() + std::ptrdiff_t(slot) * atlas.subBlocks.count());
  atlas.slotUpload[slot] = ++uploadSerial;
}

void GpuBrickCache::Impl::brickMetadata(const StoreEntry& entry, const Atlas& atlas,
                                        std::span<const std::byte> voxels) {
  const auto& header = entry.store->header();
  const std::uint32_t edge = atlas.shape.edge;
  subBlockRanges(voxels, header.type, edge, entry.store->layout().apron(), atlas.subBlocks,
                 rangeScratch);
  const double minSpacing = referenceStep(header);
  subBlockVariation(voxels, header.type, edge, entry.store->layout().apron(), atlas.subBlocks,
                    {minSpacing / header.spacing[0], minSpacing / header.spacing[1],
                     minSpacing / header.spacing[2]},
                    variationScratch);
}

std::optional<std::uint32_t> GpuBrickCache::Impl::enterPool(StoreEntry& entry, Atlas& atlas,
                                                            const PageKey& page, bool empty,
                                                            std::span<const std::byte> payload,
                                                            std::span<const std::byte> voxels,
                                                            FrameStats& stats) {
  codec::VqBrickArrays arrays;
  if (empty) {
    // An empty brick (constant at the background, an integer here) as vq
    // arrays: mean 0 * step over base = background, entry 0 (zeros) of both
    // codebooks, range [background, background]: exactly the background.
    const auto background = float(entry.store->header().background);
    arrays.layout = entry.vqLayout;
    arrays.base = arrays.lo = arrays.hi = background;
    zeroBody.resize(entry.vqLayout.bodySize);
    arrays.body = zeroBody;
  } else if (codec::vqUnpack(*entry.vqCodec, entry.store->brickShape(), payload, arrays) ||
             arrays.runCount != 0 ||
             detail::kPoolSlotHeaderBytes + arrays.body.size() > atlas.pool->slotBytes()) {
    // The payload decoded on the CPU already, so it unpacks; NaN/Inf runs
    // (f32) are not the GPU decoder's.
    ++vqCpuFallbacks;
    ++stats.vqCpuFallbacks;
    return std::nullopt;
  }
  const auto insertion = atlas.pool->pages().insert(page);
  if (!insertion) return std::nullopt;  // every pool slot pinned by this frame
  const auto start = std::chrono::steady_clock::now();
  const std::size_t bytes = atlas.pool->upload(insertion->slot, arrays);
  stats.uploadMs +=
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  stats.bytesUploaded += bytes;
  ++stats.poolUploads;
  ++poolUploads;
  poolUploadBytes += bytes;
  brickMetadata(entry, atlas, voxels);
  std::copy(rangeScratch.begin(), rangeScratch.end(), atlas.pool->ranges(insertion->slot));
  std::copy(variationScratch.begin(), variationScratch.end(),
            atlas.pool->variation(insertion->slot));
  return insertion->slot;
}

void GpuBrickCache::Impl::decodeFromPool(const StoreEntry& entry, Atlas& atlas,
                                         std::uint32_t poolSlot, std::uint32_t slot,
                                         FrameStats& stats) {
  const auto start = std::chrono::steady_clock::now();
  const std::uint32_t edge = atlas.shape.edge;
  vqDecoder.enqueue(atlas.shape.type, *atlas.pool, poolSlot, *entry.vqBooks, atlas.texture,
                    atlas.slotOrigin(slot), {edge, edge, edge});
  const std::size_t n = atlas.subBlocks.count();
  std::copy_n(atlas.pool->ranges(poolSlot), n,
              atlas.slotRanges.begin() + std::ptrdiff_t(slot) * std::ptrdiff_t(n));
  std::copy_n(atlas.pool->variation(poolSlot), n,
              atlas.slotVariation.begin() + std::ptrdiff_t(slot) * std::ptrdiff_t(n));
  atlas.slotUpload[slot] = ++uploadSerial;
  ++gpuDecodes;
  ++stats.gpuDecodes;
  stats.gpuDecodeMs +=
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

void GpuBrickCache::Impl::waitForPbo() {
  if (!pboFence) return;
  glClientWaitSync(pboFence, GL_SYNC_FLUSH_COMMANDS_BIT, GLuint64{10'000'000'000});
  glDeleteSync(pboFence);
  pboFence = nullptr;
}

void GpuBrickCache::Impl::finishUploads(FrameStats& stats) {
  if (vqDecoder.pending() > 0) {
    const auto start = std::chrono::steady_clock::now();
    vqDecoder.flush();
    stats.gpuDecodeMs +=
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  }
  // Dispatches since the last count, those of flushes before an atlas grew included.
  stats.gpuDecodeDispatches += std::uint32_t(vqDecoder.dispatches() - gpuDecodeDispatches);
  gpuDecodeDispatches = vqDecoder.dispatches();
  if (!pboMap || pboOffset == 0) return;
  waitForPbo();
  pboFence = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);
  pboOffset = 0;
}

void GpuBrickCache::Impl::notifyArrived() {
  std::function<void()> callback;
  {
    std::lock_guard lock(arrivedMutex);
    callback = arrived;
  }
  if (callback) callback();
}

std::optional<std::uint32_t> GpuBrickCache::Impl::load(StoreId id, const BrickKey& key,
                                                       FrameStats& stats, bool wait) {
  StoreEntry& entry = storeEntry(id);
  Atlas& atlas = *atlases[entry.atlas];
  const PageKey page{id, key};
  if (entry.failed.count(key)) return std::nullopt;  // waiting for its retry
  // Deferred filtering (ch. 52): a brick whose compressed form is in the pool
  // is decoded from it on the GPU, without a read or an upload.
  const bool pooled = entry.usesPool() && atlas.pool != nullptr;
  if (pooled) {
    if (const auto poolSlot = atlas.pool->pages().acquire(page)) {
      const auto insertion = insertSlot(atlas, page);
      if (!insertion) return std::nullopt;
      ++poolHits;
      ++stats.poolHits;
      decodeFromPool(entry, atlas, *poolSlot, insertion->slot, stats);
      return insertion->slot;
    }
  }
  const bool retry = entry.failed.failedBefore(key);
  if (retry) {
    // A CPU cache's prefetch skips a brick whose last load failed; only
    // acquire reads it again, so a due retry waits for its read.
    ++entry.loadRetries;
    wait = true;
  }
  const brickstore::BrickInfo* info = entry.store->find(key);
  // Empty bricks go through the pool too (slices and views without empty-space
  // culling draw them): as constant vq arrays, without a payload.
  const bool emptyBrick = pooled && info && info->empty();
  const bool vqBrick = pooled && info && (emptyBrick || info->codecId == entry.vqCodecId);
  // The compressed form of a vq brick into the pool, then decoded from there
  // into `slot`; false when it must be uploaded decoded instead.
  auto throughPool = [&](std::uint32_t slot, std::span<const std::byte> voxels) {
    const auto poolSlot = enterPool(entry, atlas, page, emptyBrick, payloadScratch, voxels, stats);
    if (!poolSlot) return false;
    decodeFromPool(entry, atlas, *poolSlot, slot, stats);
    return true;
  };
  if (!entry.cpuCache) {
    const auto insertion = insertSlot(atlas, page);
    if (!insertion) return std::nullopt;
    const std::span<std::byte> voxels{scratch.data(), entry.store->brickShape().byteSize()};
    ++bricksRead;
    ++stats.bricksRead;
    std::error_code ec;
    if (vqBrick && !emptyBrick) {
      // One read: the payload is decoded on the CPU for the slot's sub-block
      // ranges (and as the fallback) and its arrays go to the pool.
      ec = entry.store->readPayload(key, payloadScratch);
      if (!ec) ec = entry.vqCodec->decode(entry.store->brickShape(), payloadScratch, voxels);
    } else {
      ec = entry.store->readBrick(key, codecs, voxels);
    }
    if (ec) {
      atlas.pageTable.erase(page);
      markFailed(entry, key, ec, stats);
      return std::nullopt;
    }
    if (retry) entry.failed.erase(key);
    if (vqBrick && throughPool(insertion->slot, voxels)) return insertion->slot;
    uploadBrick(entry, atlas, insertion->slot, voxels, stats);
    stats.bytesUploaded += atlas.uploadUnitBytes;
    return insertion->slot;
  }
  brickstore::PinnedBrick brick;
  if (wait) {
    brickstore::AcquireResult r = entry.cpuCache->acquire(key);
    if (!r) {
      markFailed(entry, key, r.error, stats);
      return std::nullopt;
    }
    brick = std::move(r.brick);
    if (retry) entry.failed.erase(key);
  } else if (auto resident = entry.cpuCache->tryAcquire(key)) {
    brick = std::move(*resident);
  } else {
    if (const auto ec = entry.cpuCache->lastFailure(key)) markFailed(entry, key, *ec, stats);
    return std::nullopt;
  }
  const auto insertion = insertSlot(atlas, page);
  if (!insertion) return std::nullopt;
  ++bricksRead;
  ++stats.bricksRead;
  // The CPU cache holds decoded bricks: the pool's arrays need the payload
  // too, one more (small) read on this thread; if it fails, the decoded brick
  // is uploaded as it is.
  if (vqBrick && (emptyBrick || !entry.store->readPayload(key, payloadScratch)) &&
      throughPool(insertion->slot, brick.voxels()))
    return insertion->slot;
  uploadBrick(entry, atlas, insertion->slot, brick.voxels(), stats);
  stats.bytesUploaded += atlas.uploadUnitBytes;
  return insertion->slot;
}

GpuBrickCache::GpuBrickCache(GlContext& context, const codec::CodecRegistry& codecs,
                             const GpuCacheOptions& options) {
  context.makeCurrent();
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  impl_ = std::make_unique<Impl>(context, codecs, options);
}

GpuBrickCache::~GpuBrickCache() = default;

StoreId GpuBrickCache::addStore(std::shared_ptr<const brickstore::Store> store) {
  return impl_->addStore(std::move(store));
}

std::uint32_t GpuBrickCache::storeCount() const {
  return std::uint32_t(impl_->stores.size());
}

const brickstore::Store& GpuBrickCache::store(StoreId id) const {
  return *impl_->storeEntry(id).store;
}

void GpuBrickCache::setBrickArrivedCallback(std::function<void()> callback) {
  std::lock_guard lock(impl_->arrivedMutex);
  impl_->arrived = std::move(callback);
}

GpuCacheCounters GpuBrickCache::counters() const {
  GpuCacheCounters c;
  c.hits = impl_->retired.hits;
  c.misses = impl_->retired.misses;
  c.uploads = impl_->retired.uploads;
  c.evictions = impl_->retired.evictions;
  for (const auto& atlas : impl_->atlases) {
    const PageTableCounters p = atlas->pageTable.counters();
    c.hits += p.hits;
    c.misses += p.misses;
    c.uploads += p.uploads;
    c.evictions += p.evictions;
    c.residentSlots += p.resident;
    c.slotCount += atlas->capacitySlots();
    c.atlasBytes += atlas->bytes();
    c.allocatedSlots += atlas->pageTable.slotCount();
    c.allocatedAtlasBytes += atlas->allocatedBytes();
  }
  c.atlases = std::uint32_t(impl_->atlases.size());
  for (const auto& atlas : impl_->atlases) {
    std::uint64_t resident = atlas->pageTable.counters().resident;
    if (atlas->pool) {
      const PageTable& pool = atlas->pool->pages();
      c.poolBytes += atlas->pool->bytes() + atlas->poolCodebookBytes;
      c.poolSlots += pool.slotCount();
      c.poolResident += pool.counters().resident;
      // Distinct bricks: those in the pool, and decoded ones that are not.
      resident = pool.counters().resident;
      for (std::uint32_t s = 0; s < atlas->pageTable.slotCount(); ++s)
        if (const auto& key = atlas->pageTable.keyAt(s); key && !pool.find(*key)) ++resident;
    }
    c.gpuResidentBricks += resident;
  }
  c.gpuDecodes = impl_->gpuDecodes;
  c.gpuDecodeDispatches = impl_->gpuDecodeDispatches;
  c.poolHits = impl_->poolHits;
  c.poolUploads = impl_->poolUploads;
  c.poolUploadBytes = impl_->poolUploadBytes;
  c.vqCpuFallbacks = impl_->vqCpuFallbacks;
  c.bricksRead = impl_->bricksRead;
  for (const auto& entry : impl_->stores) {
    if (!entry->cpuCache) continue;
    const brickstore::BrickCacheCounters b = entry->cpuCache->counters();
    c.cpu.hits += b.hits;
    c.cpu.misses += b.misses;
    c.cpu.sharedLoads += b.sharedLoads;
    c.cpu.emptyHits += b.emptyHits;
    c.cpu.prefetchLoads += b.prefetchLoads;
    c.cpu.bytesRead += b.bytesRead;
    c.cpu.bytesResident += b.bytesResident;
    c.cpu.bricksResident += b.bricksResident;
    c.cpu.evictions += b.evictions;
    c.cpu.loadErrors += b.loadErrors;
    c.cpu.overBudgetLoads += b.overBudgetLoads;
    c.cpu.cancelledPrefetches += b.cancelledPrefetches;
    c.cpu.pendingPrefetches += b.pendingPrefetches;
  }
  return c;
}

std::uint64_t GpuBrickCache::atlasBytes() const {
  std::uint64_t bytes = 0;
  for (const auto& atlas : impl_->atlases) bytes += atlas->bytes();
  return bytes;
}

std::uint32_t GpuBrickCache::slotCount(StoreId id) const {
  return impl_->atlasOf(id).capacitySlots();
}

const PageTable& GpuBrickCache::pageTable(StoreId id) const {
  return impl_->atlasOf(id).pageTable;
}

const brickstore::BrickCache* GpuBrickCache::cpuCache(StoreId id) const {
  return impl_->storeEntry(id).cpuCache.get();
}

const GpuCacheOptions& GpuBrickCache::options() const {
  return impl_->options;
}

bool GpuBrickCache::gpuVqDecode(StoreId id) const {
  const StoreEntry& entry = impl_->storeEntry(id);
  return entry.usesPool() && impl_->atlases[entry.atlas]->pool != nullptr;
}

std::optional<std::vector<std::byte>> GpuBrickCache::readBackSlot(StoreId id,
                                                                  const BrickKey& key) const {
  const StoreEntry& entry = impl_->storeEntry(id);
  const Atlas& atlas = *impl_->atlases[entry.atlas];
  const auto slot = atlas.pageTable.find(PageKey{id, key});
  if (!slot) return std::nullopt;
  const std::uint32_t edge = atlas.shape.edge;
  const auto o = atlas.slotOrigin(*slot);
  const std::size_t bytes = entry.store->brickShape().byteSize();
  std::vector<std::byte> out(bytes);
  if (atlas.packedGradients) {
    // R of RGBA8 texels is the voxel.
    std::vector<std::byte> texels(4 * bytes);
    glGetTextureSubImage(atlas.texture, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                         GLsizei(edge), GLsizei(edge), GL_RGBA, GL_UNSIGNED_BYTE,
                         GLsizei(texels.size()), texels.data());
    for (std::size_t i = 0; i < bytes; ++i) out[i] = texels[4 * i];
    return out;
  }
  if (atlas.texel.gpuBytes != codec::bytesPerVoxel(atlas.shape.type)) return std::nullopt;  // R16F
  GLint packAlignment = 4;
  glGetIntegerv(GL_PACK_ALIGNMENT, &packAlignment);
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glGetTextureSubImage(atlas.texture, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                       GLsizei(edge), GLsizei(edge), atlas.texel.format, atlas.texel.type,
                       GLsizei(out.size()), out.data());
  glPixelStorei(GL_PACK_ALIGNMENT, packAlignment);
  return out;
}

}  // namespace volstream::render
