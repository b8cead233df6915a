#include <volstream/render/renderer.h>

#include "gl_program.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_set>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <volstream/brickstore/brick_cache.h>
#include <volstream/codec/check.h>
#include <volstream/render/brick_gradients.h>
#include <volstream/render/brick_occupancy.h>
#include <volstream/render/errc.h>
#include <volstream/render/lod_selection.h>

namespace volstream::render {

using brickstore::BrickKey;

std::string FrameStats::toString() const {
  std::string levels;
  for (std::size_t L = 0; L < bricksDrawnPerLevel.size(); ++L)
    if (bricksDrawnPerLevel[L] > 0) levels += fmt::format(" L{} {}", L, bricksDrawnPerLevel[L]);
  if (levels.empty()) levels = " none";
  return fmt::format(
      "frame {}: {:.1f} ms, drawn{} ({} empty skipped), uploaded {} bricks / {:.2f} MiB, "
      "hit rate {:.3f}, completeness {:.3f} ({}/{}), samples/ray {:.1f}, resident {}/{}, "
      "evictions {}, load errors {}{}{}",
      frame, ms, levels, emptyNodes, uploads, double(bytesUploaded) / (1024.0 * 1024.0),
      cacheHitRate, completeness, bricksResident, bricksWanted, samplesPerRay, residentSlots,
      slotCount, evictions, loadErrors,
      requested > 0 ? fmt::format(", requested {}", requested) : "",
      budgetLimited ? ", capped by the GPU cache" : "");
}

namespace {

// GPU-side node record; the layout of `Node` in raycast.glsl (std430).
struct GpuNode {
  float lo[3];
  float level = -1;  // of the brick sampled; < 0: empty
  float hi[3];
  std::uint32_t maskLo = 0;  // visible sub-blocks, bits 0-31
  float offset[3];           // world -> normalised atlas: p * level-0 scale * 2^-level + offset
  std::uint32_t maskHi = 0;  // bits 32-63
  float interior[3];         // the slot's interior origin, atlas texels
  float unused = 0;
};
static_assert(sizeof(GpuNode) == 64);

struct TexelFormat {
  GLenum internal, format, type;
  double valueScale;        // texel value (normalised for integer formats) -> store value
  std::size_t gpuBytes;     // per texel in the atlas
  std::size_t uploadBytes;  // per texel sent by an upload
};

// The voxel atlas's format. `packedGradients`: u8 value and its gradient
// direction in one RGBA8 texel (see RendererOptions::precomputedGradients).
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

}  // namespace

struct Renderer::Impl {
  GlContext& context;
  std::shared_ptr<const brickstore::Store> store;
  const codec::CodecRegistry& codecs;
  RendererOptions options;
  LodSelector selector;
  TexelFormat texel;
  std::uint32_t edge = 0;                   // stored brick edge E = B + 2A
  std::size_t brickBytes = 0;               // one decoded brick in memory (what an upload reads)
  std::size_t slotBytes = 0;                // one brick in the atlas(es): texelFormat, gradients
  std::array<std::uint32_t, 3> slotGrid{};  // slots per atlas axis
  PageTable pageTable{1};
  std::unordered_set<BrickKey, brickstore::BrickKeyHash> failed;  // not retried
  std::unique_ptr<brickstore::BrickCache> cpuCache;  // decoded bricks between store and GPU
  // Persistently mapped pixel-unpack ring for uploads (RendererOptions::pboUploads).
  GLuint pbo = 0;
  std::byte* pboMap = nullptr;
  std::size_t pboBytes = 0, pboOffset = 0;
  GLsync pboFence = nullptr;
  std::uint64_t totalLoadErrors = 0;
  std::uint64_t frame = 0;
  std::vector<std::byte> scratch;
  std::array<std::uint32_t, 3> cellGrid{};
  std::vector<std::int32_t> cells;
  std::vector<GpuNode> gpuNodes;

  // Sub-block empty-space skipping: per slot, the value range of each
  // sub-block (computed on upload) and a bit mask of the visible ones under
  // the transfer function (re-classified per slot when the transfer function
  // changed since its last classification), handed to the shader per node.
  SubBlockGrid subBlocks;
  std::vector<std::pair<float, float>> slotRanges;  // slot * subBlocks.count() + s
  std::vector<std::uint64_t> slotMasks;             // bit s: sub-block s visible
  std::vector<std::uint64_t> slotClassifiedAt;      // occupancy generation; 0: never
  std::uint64_t occupancyGeneration = 0;
  std::optional<std::uint64_t> occupancyTfRevision;
  std::vector<std::pair<float, float>> rangeScratch;

  GLuint program = 0;              // the variant of this frame (one of `programs`)
  std::map<int, GLuint> programs;  // by variantKey
  GLuint vao = 0, atlas = 0, lookupBuffer = 0, tfTexture = 0, nodeBuffer = 0, counterBuffer = 0,
         fbo = 0, colour = 0, tfTableBuffer = 0, gradientAtlas = 0;
  std::vector<std::int8_t> gradientScratch;  // RGBA8_SNORM directions of one brick
  // u8 stores with pre-computed gradients: value and gradient share one RGBA8
  // texel (one trilinear fetch gives both); packScratch is one brick of them.
  bool packedGradients = false;
  std::vector<std::byte> packScratch;
  std::size_t uploadUnitBytes = 0;  // bytes one brick upload sends
  // Per-level classification tables (premultiplied colour, opacity corrected for
  // the level's step), rebuilt when the transfer function or the step changes.
  static constexpr int kTfTableSize = 4096;
  std::optional<std::pair<std::uint64_t, double>> tfTableKey;  // tf revision, step factor
  int fboWidth = 0, fboHeight = 0;
  int tfResolution = 0;
  std::uint64_t tfRevision = 0;
  std::uint64_t nodeBufferBytes = 0;

  Impl(GlContext& ctx, std::shared_ptr<const brickstore::Store> s, const codec::CodecRegistry& c,
       const RendererOptions& o)
      : context(ctx), store(std::move(s)), codecs(c), options(o), selector(*store) {}

  ~Impl() {
    cpuCache.reset();  // stops the loaders before anything they use goes
    waitForPbo();
    if (pbo) {
      glUnmapNamedBuffer(pbo);
      glDeleteBuffers(1, &pbo);
    }
    const GLuint textures[] = {atlas, tfTexture, colour, gradientAtlas};
    glDeleteTextures(4, textures);
    const GLuint buffers[] = {nodeBuffer, counterBuffer, tfTableBuffer, lookupBuffer};
    glDeleteBuffers(4, buffers);
    glDeleteFramebuffers(1, &fbo);
    glDeleteVertexArrays(1, &vao);
    for (const auto& [key, p] : programs) glDeleteProgram(p);
  }

  GLint uniform(const char* name) const { return glGetUniformLocation(program, name); }

  void createAtlas() {
    const auto& layout = store->layout();
    edge = layout.storedEdge();
    brickBytes = store->brickShape().byteSize();
    packedGradients = options.precomputedGradients && store->header().type == codec::VoxelType::kU8;
    texel = texelFormat(store->header().type, options.halfFloatAtlas, packedGradients);
    // Pre-computed gradients of other types: 4 more bytes per voxel in a second atlas.
    const std::size_t voxels = std::size_t(edge) * edge * edge;
    const bool gradientAtlasNeeded = options.precomputedGradients && !packedGradients;
    slotBytes = voxels * (texel.gpuBytes + (gradientAtlasNeeded ? 4 : 0));
    uploadUnitBytes = voxels * (texel.uploadBytes + (gradientAtlasNeeded ? 4 : 0));
    const std::uint64_t wanted = options.gpuBudgetBytes / slotBytes;
    if (wanted < 1)
      throw Error(Errc::kInvalidArgument,
                  fmt::format("GPU budget of {} bytes holds no brick of {} bytes ({}^3 {})",
                              options.gpuBudgetBytes, slotBytes, edge,
                              codec::toString(store->header().type)));
    GLint maxSize = 0;
    glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &maxSize);
    const std::uint64_t perAxis = std::max<std::uint64_t>(1, std::uint64_t(maxSize) / edge);
    // A near-cubic grid of whole slots whose product never exceeds the budget.
    std::uint64_t nx = 1;
    while ((nx + 1) * (nx + 1) * (nx + 1) <= wanted) ++nx;
    nx = std::min(nx, perAxis);
    std::uint64_t ny = 1;
    while (nx * (ny + 1) * (ny + 1) <= wanted) ++ny;
    ny = std::min(ny, perAxis);
    const std::uint64_t nz = std::min(perAxis, std::max<std::uint64_t>(1, wanted / (nx * ny)));
    slotGrid = {std::uint32_t(nx), std::uint32_t(ny), std::uint32_t(nz)};
    pageTable = PageTable(std::uint32_t(nx * ny * nz));
    glCreateTextures(GL_TEXTURE_3D, 1, &atlas);
    glTextureStorage3D(atlas, 1, texel.internal, GLsizei(nx * edge), GLsizei(ny * edge),
                       GLsizei(nz * edge));
    glTextureParameteri(atlas, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTextureParameteri(atlas, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    for (GLenum wrap : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
      glTextureParameteri(atlas, wrap, GL_CLAMP_TO_EDGE);
    if (gradientAtlasNeeded) {
      glCreateTextures(GL_TEXTURE_3D, 1, &gradientAtlas);
      glTextureStorage3D(gradientAtlas, 1, GL_RGBA8_SNORM, GLsizei(nx * edge), GLsizei(ny * edge),
                         GLsizei(nz * edge));
      glTextureParameteri(gradientAtlas, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTextureParameteri(gradientAtlas, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      for (GLenum wrap : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
        glTextureParameteri(gradientAtlas, wrap, GL_CLAMP_TO_EDGE);
    }
    scratch.resize(brickBytes);
    const std::string& glRenderer = context.renderer();
    const bool software = glRenderer.find("llvmpipe") != std::string::npos ||
                          glRenderer.find("softpipe") != std::string::npos;
    if (options.pboUploads.value_or(!software)) {
      pboBytes = std::max<std::size_t>(
          2 * uploadUnitBytes, std::min<std::uint64_t>(options.uploadBytesPerFrame, 64u << 20) /
                                   uploadUnitBytes * uploadUnitBytes);
      glCreateBuffers(1, &pbo);
      const GLbitfield flags = GL_MAP_WRITE_BIT | GL_MAP_PERSISTENT_BIT | GL_MAP_COHERENT_BIT;
      glNamedBufferStorage(pbo, GLsizeiptr(pboBytes), nullptr, flags);
      pboMap = static_cast<std::byte*>(glMapNamedBufferRange(pbo, 0, GLsizeiptr(pboBytes), flags));
      if (!pboMap)
        throw Error(Errc::kGlError,
                    fmt::format("cannot map a {} byte pixel-unpack buffer", pboBytes));
    }
    if (options.cpuCacheBytes > 0)
      cpuCache = std::make_unique<brickstore::BrickCache>(
          store, codecs, std::max<std::uint64_t>(options.cpuCacheBytes, brickBytes),
          std::max(1, options.loaderThreads));

    subBlocks = subBlockGrid(layout.brickSize());
    const std::uint32_t slots = pageTable.slotCount();
    slotRanges.assign(std::size_t(slots) * subBlocks.count(), {0.0f, -1.0f});
    slotClassifiedAt.assign(slots, 0);
    slotMasks.assign(slots, 0);

    const auto& n0 = layout.bricksPerAxis(0);
    cellGrid = {n0[0], n0[1], n0[2]};
    cells.resize(std::size_t(n0[0]) * n0[1] * n0[2]);
    glCreateBuffers(1, &lookupBuffer);
    glNamedBufferStorage(lookupBuffer, GLsizeiptr(cells.size() * sizeof(cells[0])), nullptr,
                         GL_DYNAMIC_STORAGE_BIT);
    spdlog::info(
        "GPU brick atlas: {} slots ({}x{}x{}) of {}^3 {}, {:.1f} MiB of a {:.1f} MiB budget",
        pageTable.slotCount(), nx, ny, nz, edge, codec::toString(store->header().type),
        double(atlasBytes()) / 1048576.0, double(options.gpuBudgetBytes) / 1048576.0);
  }

  std::uint64_t atlasBytes() const { return std::uint64_t(pageTable.slotCount()) * slotBytes; }

  std::array<std::uint32_t, 3> slotOrigin(std::uint32_t slot) const {
    return {slot % slotGrid[0] * edge, slot / slotGrid[0] % slotGrid[1] * edge,
            slot / (slotGrid[0] * slotGrid[1]) * edge};
  }

  // The ray caster variant for this mode, shading and voxel type, compiled on
  // first use (raycast.glsl's defines; the compute or the fragment entry point).
  GLuint variant(RenderMode mode, bool shading) {
    const bool nan = store->header().type == codec::VoxelType::kF32;
    const bool compute = options.caster == RayCaster::kCompute;
    const bool gradients = options.precomputedGradients;
    const int key = int(mode) * 16 + (gradients ? 8 : 0) + (shading ? 4 : 0) + (nan ? 2 : 0) +
                    (compute ? 1 : 0);
    if (const auto it = programs.find(key); it != programs.end()) return it->second;
    const std::string prelude = fmt::format(
        "#version 450 core\n#define VS_MODE {}\n#define VS_SHADING {}\n"
        "#define VS_NAN_VOXELS {}\n#define VS_GRADIENTS {}\n#line 1\n",
        int(mode), shading ? 1 : 0, nan ? 1 : 0,
        packedGradients ? 2
        : gradients     ? 1
                        : 0);
    const std::string body = prelude + std::string(detail::embeddedShader("raycast.glsl"));
    const std::string name =
        fmt::format("raycast ({}{}, {})", toString(mode), shading ? ", shaded" : "",
                    compute ? "compute" : "fragment");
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

  // Rebuilds the per-level tables when the transfer function or step changed:
  // entry i of level L is the tf at i / (size - 1), colour premultiplied by the
  // opacity corrected to a step of stepFactor * 2^L reference steps (ch. 20).
  void uploadClassificationTables(const TransferFunction& tf, double stepFactor) {
    const std::pair<std::uint64_t, double> key{tf.revision(), stepFactor};
    if (tfTableKey == key) return;
    tfTableKey = key;
    const int levels = store->layout().levelCount();
    std::vector<std::array<float, 4>> tfTable(std::size_t(levels) * kTfTableSize);
    for (int i = 0; i < kTfTableSize; ++i) {
      const auto c = tf.sample(double(i) / double(kTfTableSize - 1));
      for (int L = 0; L < levels; ++L) {
        const double alpha = 1.0 - std::pow(1.0 - c[3], stepFactor * std::ldexp(1.0, L));
        tfTable[std::size_t(L) * kTfTableSize + std::size_t(i)] = {
            float(c[0] * alpha), float(c[1] * alpha), float(c[2] * alpha), float(alpha)};
      }
    }
    glDeleteBuffers(1, &tfTableBuffer);
    glCreateBuffers(1, &tfTableBuffer);
    glNamedBufferStorage(tfTableBuffer, GLsizeiptr(tfTable.size() * sizeof(tfTable[0])),
                         tfTable.data(), 0);
  }

  void createPipeline() {
    variant(RenderMode::kDvr, false);  // fail at construction, not at the first frame
    glCreateVertexArrays(1, &vao);
    glCreateBuffers(1, &counterBuffer);
    glNamedBufferStorage(counterBuffer, 2 * sizeof(GLuint), nullptr,
                         GL_DYNAMIC_STORAGE_BIT | GL_MAP_READ_BIT);
    glCreateBuffers(1, &nodeBuffer);
    glCreateTextures(GL_TEXTURE_1D, 1, &tfTexture);
    glCreateFramebuffers(1, &fbo);
  }

  void uploadTransferFunction(const TransferFunction& tf) {
    if (tf.revision() == tfRevision && tfResolution == tf.resolution()) return;
    if (tf.resolution() != tfResolution) {
      glDeleteTextures(1, &tfTexture);
      glCreateTextures(GL_TEXTURE_1D, 1, &tfTexture);
      glTextureStorage1D(tfTexture, 1, GL_RGBA32F, tf.resolution());
      glTextureParameteri(tfTexture, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTextureParameteri(tfTexture, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      glTextureParameteri(tfTexture, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
      tfResolution = tf.resolution();
    }
    glTextureSubImage1D(tfTexture, 0, 0, tf.resolution(), GL_RGBA, GL_FLOAT, tf.table().data());
    tfRevision = tf.revision();
  }

  void ensureFramebuffer(int width, int height) {
    if (width == fboWidth && height == fboHeight) return;
    if (colour) glDeleteTextures(1, &colour);
    glCreateTextures(GL_TEXTURE_2D, 1, &colour);
    glTextureStorage2D(colour, 1, GL_RGBA32F, width, height);
    glNamedFramebufferTexture(fbo, GL_COLOR_ATTACHMENT0, colour, 0);
    if (glCheckNamedFramebufferStatus(fbo, GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw Error(Errc::kGlError,
                  fmt::format("{}x{} RGBA32F framebuffer incomplete", width, height));
    fboWidth = width;
    fboHeight = height;
  }

  // Marks `key` unreadable (its ancestor is drawn instead; not retried).
  void markFailed(const BrickKey& key, std::error_code ec, FrameStats& stats) {
    failed.insert(key);
    ++stats.loadErrors;
    ++totalLoadErrors;
    spdlog::warn("{}: brick {} unreadable ({}); its ancestor is drawn instead", store->path(),
                 key.toString(), ec.message());
  }

  // Uploads one decoded brick into `slot`: through the persistently mapped
  // pixel-unpack ring when PBO uploads are on, else straight from memory.
  void uploadBrick(std::uint32_t slot, std::span<const std::byte> voxels, FrameStats& stats) {
    const auto start = std::chrono::steady_clock::now();
    const auto o = slotOrigin(slot);
    std::span<const std::byte> payload = voxels;
    if (packedGradients) {
      // R: the voxel; G, B, A: its gradient direction, [-127, 127] + 128.
      brickGradients(voxels, store->header().type, edge, store->header().spacing, gradientScratch);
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
    glTextureSubImage3D(atlas, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                        GLsizei(edge), GLsizei(edge), texel.format, texel.type, source);
    if (pboMap) glBindBuffer(GL_PIXEL_UNPACK_BUFFER, 0);
    if (gradientAtlas) {
      brickGradients(voxels, store->header().type, edge, store->header().spacing, gradientScratch);
      glTextureSubImage3D(gradientAtlas, 0, GLint(o[0]), GLint(o[1]), GLint(o[2]), GLsizei(edge),
                          GLsizei(edge), GLsizei(edge), GL_RGBA, GL_BYTE, gradientScratch.data());
    }
    stats.uploadMs +=
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    subBlockRanges(voxels, store->header().type, edge, store->layout().apron(), subBlocks,
                   rangeScratch);
    std::copy(rangeScratch.begin(), rangeScratch.end(),
              slotRanges.begin() + std::ptrdiff_t(slot) * subBlocks.count());
    slotClassifiedAt[slot] = 0;
  }

  void waitForPbo() {
    if (!pboFence) return;
    glClientWaitSync(pboFence, GL_SYNC_FLUSH_COMMANDS_BIT, GLuint64{10'000'000'000});
    glDeleteSync(pboFence);
    pboFence = nullptr;
  }

  // Reads (or takes from the CPU cache), decodes and uploads `key` into a
  // fresh slot. Returns the slot, or nullopt when no slot is free of pins, the
  // brick is unreadable (counted, not retried), or — with `wait` false and a
  // CPU cache — it is not decoded yet (the caller asks the loaders for it).
  std::optional<std::uint32_t> load(const BrickKey& key, FrameStats& stats, bool wait) {
    if (failed.count(key)) return std::nullopt;
    if (!cpuCache) {
      const auto insertion = pageTable.insert(key);
      if (!insertion) return std::nullopt;
      if (const std::error_code ec = store->readBrick(key, codecs, scratch)) {
        pageTable.erase(key);
        markFailed(key, ec, stats);
        return std::nullopt;
      }
      uploadBrick(insertion->slot, scratch, stats);
      stats.bytesUploaded += uploadUnitBytes;
      return insertion->slot;
    }
    brickstore::PinnedBrick brick;
    if (wait) {
      brickstore::AcquireResult r = cpuCache->acquire(key);
      if (!r) {
        markFailed(key, r.error, stats);
        return std::nullopt;
      }
      brick = std::move(r.brick);
    } else if (auto resident = cpuCache->tryAcquire(key)) {
      brick = std::move(*resident);
    } else {
      if (const auto ec = cpuCache->lastFailure(key)) markFailed(key, *ec, stats);
      return std::nullopt;
    }
    const auto insertion = pageTable.insert(key);
    if (!insertion) return std::nullopt;
    uploadBrick(insertion->slot, brick.voxels(), stats);
    stats.bytesUploaded += uploadUnitBytes;
    return insertion->slot;
  }

  // The visible sub-blocks of `slot` under `tf` (bit s set: something
  // visible), classified again only when the transfer function changed.
  std::uint64_t visibleSubBlocks(std::uint32_t slot, const TransferFunction& tf) {
    if (slotClassifiedAt[slot] == occupancyGeneration) return slotMasks[slot];
    slotClassifiedAt[slot] = occupancyGeneration;
    std::uint64_t mask = 0;
    const auto* range = slotRanges.data() + std::size_t(slot) * subBlocks.count();
    for (std::uint32_t s = 0; s < subBlocks.count(); ++s, ++range)
      if (range->first <= range->second && tf.anyVisible(range->first, range->second))
        mask |= std::uint64_t{1} << s;
    slotMasks[slot] = mask;
    return mask;
  }

  Frame render(const Camera& camera, const TransferFunction& tfIn, const RenderSettings& settings);
};

Frame Renderer::Impl::render(const Camera& camera, const TransferFunction& tfIn,
                             const RenderSettings& settings) {
  const auto start = std::chrono::steady_clock::now();
  const CameraFrame view(camera, settings.width, settings.height);
  if (!(settings.stepFactor > 0) || !std::isfinite(settings.stepFactor) ||
      !(settings.lodTolerancePx >= 0) || std::isnan(settings.errorBudget) ||
      !(settings.ertThreshold > 0))
    throw Error(Errc::kInvalidArgument,
                fmt::format("render settings out of range: step factor {} (> 0), LOD tolerance {} "
                            "(>= 0), ERT threshold {} (> 0)",
                            settings.stepFactor, settings.lodTolerancePx, settings.ertThreshold));
  const auto& header = store->header();
  const auto& layout = store->layout();
  const TransferFunction tf = bindToStore(tfIn, header);
  const bool iso = settings.mode == RenderMode::kIso;
  const double isoValue = iso ? resolveIsoValue(settings.isoValue, tf) : 0.0;
  // What empty-space culling classifies against: the tf, or in iso mode
  // "at or above the iso value".
  std::optional<TransferFunction> isoTf;
  if (iso) isoTf = isoCullingFunction(tf, isoValue);
  const TransferFunction& cullTf = iso ? *isoTf : tf;
  uploadTransferFunction(tf);
  uploadClassificationTables(tf, settings.stepFactor);
  if (occupancyTfRevision != cullTf.revision()) {
    occupancyTfRevision = cullTf.revision();
    ++occupancyGeneration;
  }
  const bool skipSubBlocks = settings.emptySpaceSkipping && settings.mode != RenderMode::kMip;
  const bool shading = settings.shading || iso;
  program = variant(settings.mode, shading);
  ++frame;
  pageTable.beginFrame();
  const PageTableCounters before = pageTable.counters();
  FrameStats stats;
  stats.frame = frame;
  stats.bricksDrawnPerLevel.assign(std::size_t(layout.levelCount()), 0);

  // 1. Which nodes the view needs. One slot stays free of the wanted set, so
  // that pins (wanted + fallback ancestors <= wanted) never fill the atlas and
  // every frame can load at least one missing brick: a static view converges.
  SelectionSettings sel;
  sel.lodTolerancePx = settings.lodTolerancePx;
  sel.errorBudget = settings.errorBudget;
  sel.emptySpaceCulling = skipSubBlocks;
  sel.maxBricks = std::max<std::size_t>(1, pageTable.slotCount() - 1);
  const Selection selection = selector.select(view, cullTf, sel);
  stats.budgetLimited = selection.budgetLimited;

  // 2. Pin what is resident; find a stand-in for what is not.
  struct Draw {
    std::size_t node;
    std::optional<BrickKey> source;  // the brick sampled (the node's own or an ancestor)
    std::uint32_t slot = 0;
  };
  std::vector<Draw> draws;
  std::vector<std::size_t> missing;  // indices into draws
  for (std::size_t n = 0; n < selection.nodes.size(); ++n) {
    const SelectedNode& node = selection.nodes[n];
    if (node.empty) continue;
    Draw d{n, std::nullopt, 0};
    if (const auto slot = pageTable.acquire(node.key)) {
      d.source = node.key;
      d.slot = *slot;
    } else {
      missing.push_back(draws.size());
    }
    draws.push_back(d);
  }
  const BrickKey root{std::uint32_t(layout.levelCount() - 1), 0, 0, 0};
  auto fallback = [&](Draw& d) {
    for (auto key = layout.parent(selection.nodes[d.node].key); key; key = layout.parent(*key))
      if (const auto slot = pageTable.touch(*key)) {
        d.source = *key;
        d.slot = *slot;
        return true;
      }
    return false;
  };
  for (std::size_t m : missing)
    if (!fallback(draws[m]) && !pageTable.find(root) && !failed.count(root)) {
      // Nothing resident above this node: the root is loaded now, whatever the
      // upload budget, because otherwise the frame would have a hole.
      load(root, stats, /*wait=*/true);
      fallback(draws[m]);
    }

  // 3. Load missing bricks, largest screen error first, within the per-frame
  // byte budget (always at least one).
  std::sort(missing.begin(), missing.end(), [&](std::size_t a, std::size_t b) {
    const auto& na = selection.nodes[draws[a].node];
    const auto& nb = selection.nodes[draws[b].node];
    if (na.projectedVoxelPx != nb.projectedVoxelPx)
      return na.projectedVoxelPx > nb.projectedVoxelPx;
    return na.key < nb.key;
  });
  // With a CPU cache, what is not uploaded now is requested from its loader
  // threads (the same priorities; the newest frame's list replaces older ones),
  // and without waitForBricks a frame uploads only bricks already decoded.
  const bool wait = !cpuCache || options.waitForBricks;
  bool uploadsDone = false;  // the upload budget is spent, or no slot is free of pins
  std::vector<brickstore::PrefetchRequest> requests;  // for the CPU cache's loaders
  for (std::size_t m : missing) {
    Draw& d = draws[m];
    const SelectedNode& node = selection.nodes[d.node];
    if (const auto slot = pageTable.touch(node.key)) {  // the root, loaded above
      d.source = node.key;
      d.slot = *slot;
      continue;
    }
    if (failed.count(node.key)) continue;
    if (!uploadsDone && stats.bytesUploaded > 0 &&
        stats.bytesUploaded + uploadUnitBytes > options.uploadBytesPerFrame)
      uploadsDone = true;
    if (!uploadsDone) {
      if (const auto slot = load(node.key, stats, wait)) {
        d.source = node.key;
        d.slot = *slot;
        continue;
      }
      if (failed.count(node.key)) continue;
      // Waiting, nullopt means every slot is pinned (cannot happen while
      // wanted < slots; defensive); else the brick is not decoded yet.
      if (wait) uploadsDone = true;
    }
    if (cpuCache) requests.push_back({node.key, float(node.projectedVoxelPx)});
  }
  if (cpuCache) {
    stats.requested = std::uint32_t(requests.size());
    cpuCache->prefetch(std::move(requests));
  }
  if (pboMap && pboOffset > 0) {
    waitForPbo();
    pboFence = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);  // this frame's uploads
    pboOffset = 0;
  }

  // A wanted brick that cannot be read is replaced by its nearest readable
  // ancestor, loaded now if need be, rather than by whatever coarser brick
  // happens to be resident.
  for (std::size_t m : missing) {
    Draw& d = draws[m];
    const BrickKey& key = selection.nodes[d.node].key;
    if (!failed.count(key)) continue;
    for (auto a = layout.parent(key); a; a = layout.parent(*a)) {
      if (d.source && (*d.source == *a)) break;  // already the nearest
      if (const auto slot = pageTable.touch(*a)) {
        d.source = *a;
        d.slot = *slot;
        break;
      }
      if (failed.count(*a)) continue;
      if (const auto slot = load(*a, stats, /*wait=*/true)) {
        d.source = *a;
        d.slot = *slot;
        break;
      }
      if (!failed.count(*a)) break;  // no slot free of pins
    }
  }

  // 4. The per-frame lookup grid (level-0 brick cells -> node) and node records.
  std::fill(cells.begin(), cells.end(), -1);
  gpuNodes.clear();
  const std::uint32_t B = layout.brickSize(), A = layout.apron();
  const std::array<double, 3> atlasSize{double(slotGrid[0] * edge), double(slotGrid[1] * edge),
                                        double(slotGrid[2] * edge)};
  const double minSpacing = referenceStep(header);
  auto addNode = [&](const SelectedNode& node, const Draw* d) {
    const std::int32_t index = std::int32_t(gpuNodes.size());
    const auto fp = layout.footprint(node.key);
    const Box3 box = selector.nodeBox(node.key);
    GpuNode g{};
    g.lo[0] = float(box.lo.x), g.lo[1] = float(box.lo.y), g.lo[2] = float(box.lo.z);
    g.hi[0] = float(box.hi.x), g.hi[1] = float(box.hi.y), g.hi[2] = float(box.hi.z);
    if (d && d->source) {
      const BrickKey& s = *d->source;
      const auto origin = slotOrigin(d->slot);
      const std::uint32_t brickOrigin[3] = {s.i * B, s.j * B, s.k * B};
      for (int a = 0; a < 3; ++a) {
        g.offset[a] = float((double(origin[std::size_t(a)]) + double(A) - double(brickOrigin[a])) /
                            atlasSize[std::size_t(a)]);
        g.interior[a] = float(origin[std::size_t(a)] + A);
      }
      g.level = float(s.level);
      const std::uint64_t mask =
          skipSubBlocks ? visibleSubBlocks(d->slot, cullTf) : ~std::uint64_t{0};
      g.maskLo = std::uint32_t(mask);
      g.maskHi = std::uint32_t(mask >> 32);
      ++stats.bricksDrawnPerLevel[s.level];
      ++stats.bricksDrawn;
    }
    gpuNodes.push_back(g);
    for (std::uint64_t k = fp.lo[2] / B; k < (fp.hi[2] + B - 1) / B; ++k)
      for (std::uint64_t j = fp.lo[1] / B; j < (fp.hi[1] + B - 1) / B; ++j)
        for (std::uint64_t i = fp.lo[0] / B; i < (fp.hi[0] + B - 1) / B; ++i)
          cells[std::size_t((k * cellGrid[1] + j) * cellGrid[0] + i)] = index;
  };
  for (const SelectedNode& node : selection.nodes)
    if (node.empty) {
      addNode(node, nullptr);
      ++stats.emptyNodes;
    }
  for (const Draw& d : draws) {
    addNode(selection.nodes[d.node], &d);
    ++stats.bricksWanted;
    if (d.source == selection.nodes[d.node].key) ++stats.bricksResident;
    if (!d.source) ++stats.holes;
  }
  if (gpuNodes.empty()) gpuNodes.push_back(GpuNode{});  // a zero-sized SSBO cannot be bound
  glNamedBufferSubData(lookupBuffer, 0, GLsizeiptr(cells.size() * sizeof(cells[0])), cells.data());
  const std::uint64_t nodeBytes = gpuNodes.size() * sizeof(GpuNode);
  if (nodeBytes > nodeBufferBytes) {
    glDeleteBuffers(1, &nodeBuffer);
    glCreateBuffers(1, &nodeBuffer);
    nodeBufferBytes = std::max<std::uint64_t>(nodeBytes, 2 * nodeBufferBytes);
    glNamedBufferStorage(nodeBuffer, GLsizeiptr(nodeBufferBytes), nullptr, GL_DYNAMIC_STORAGE_BIT);
  }
  glNamedBufferSubData(nodeBuffer, 0, GLsizeiptr(nodeBytes), gpuNodes.data());
  const GLuint zeros[2] = {0, 0};
  glNamedBufferSubData(counterBuffer, 0, sizeof(zeros), zeros);

  // 5. Ray cast.
  ensureFramebuffer(settings.width, settings.height);
  glBindFramebuffer(GL_FRAMEBUFFER, fbo);
  glViewport(0, 0, settings.width, settings.height);
  glDisable(GL_DEPTH_TEST);
  glDisable(GL_BLEND);
  glUseProgram(program);
  const Box3 volume = worldBox(header);
  auto vec3 = [&](const char* name, const Vec3& v) {
    glProgramUniform3f(program, uniform(name), float(v.x), float(v.y), float(v.z));
  };
  glProgramUniform2f(program, uniform("uViewport"), float(settings.width), float(settings.height));
  vec3("uEye", view.eye());
  vec3("uForward", view.forward());
  vec3("uRight", view.rightScaled());
  vec3("uUp", view.upScaled());
  glProgramUniform1i(program, uniform("uOrtho"), view.orthographic() ? 1 : 0);
  vec3("uBoxLo", volume.lo);
  vec3("uBoxHi", volume.hi);
  vec3("uCellSize", Vec3{header.spacing[0] * B, header.spacing[1] * B, header.spacing[2] * B});
  vec3("uInvCellSize", Vec3{1.0 / (header.spacing[0] * B), 1.0 / (header.spacing[1] * B),
                            1.0 / (header.spacing[2] * B)});
  glProgramUniform3i(program, uniform("uCellCount"), GLint(cellGrid[0]), GLint(cellGrid[1]),
                     GLint(cellGrid[2]));
  // A nudge well above float rounding of t at this scene's distances, far
  // below a voxel.
  const double sceneScale = length(view.eye() - volume.centre()) + length(volume.extent());
  glProgramUniform1f(program, uniform("uEpsilon"),
                     float(std::max(sceneScale * 4e-6, minSpacing * 1e-5)));
  glProgramUniform1f(program, uniform("uErt"), float(std::min(settings.ertThreshold, 1.0)));
  const auto [lo, hi] = tf.resolvedDomain();
  glProgramUniform2f(program, uniform("uTfMap"), float(texel.valueScale / (hi - lo)),
                     float(-lo / (hi - lo)));
  glProgramUniform1f(program, uniform("uTfResolution"), float(tf.resolution()));
  glProgramUniform3f(program, uniform("uAtlasSize"), float(atlasSize[0]), float(atlasSize[1]),
                     float(atlasSize[2]));
  glProgramUniform1f(program, uniform("uSubBlockEdge"), float(subBlocks.edge));
  glProgramUniform1i(program, uniform("uSubBlockCount"), GLint(subBlocks.perAxis));
  glProgramUniform1i(program, uniform("uSkipSubBlocks"), skipSubBlocks ? 1 : 0);
  glProgramUniform1i(program, uniform("uTfTableSize"), kTfTableSize);
  vec3("uLevel0Scale",
       Vec3{1.0 / (header.spacing[0] * atlasSize[0]), 1.0 / (header.spacing[1] * atlasSize[1]),
            1.0 / (header.spacing[2] * atlasSize[2])});
  glProgramUniform1f(program, uniform("uLevel0Step"), float(settings.stepFactor * minSpacing));
  if (iso) {
    const double x = tf.normalise(isoValue);
    const auto c = tf.sample(x);
    glProgramUniform1f(program, uniform("uIso"), float(x));
    glProgramUniform4f(program, uniform("uIsoColour"), float(c[0]), float(c[1]), float(c[2]), 1.0f);
  }
  const Lighting& light = settings.lighting;
  glProgramUniform4f(program, uniform("uLighting"), float(light.ambient), float(light.diffuse),
                     float(light.specular), float(light.power));
  glBindTextureUnit(0, atlas);
  glBindTextureUnit(2, tfTexture);
  if (gradientAtlas) glBindTextureUnit(4, gradientAtlas);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, nodeBuffer);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, counterBuffer);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 2, tfTableBuffer);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 3, lookupBuffer);
  if (options.caster == RayCaster::kCompute) {
    glBindImageTexture(0, colour, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_RGBA32F);
    glDispatchCompute(GLuint((settings.width + 7) / 8), GLuint((settings.height + 7) / 8), 1);
  } else {
    glBindVertexArray(vao);
    glDrawArrays(GL_TRIANGLES, 0, 3);
  }
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT | GL_FRAMEBUFFER_BARRIER_BIT |
                  GL_TEXTURE_UPDATE_BARRIER_BIT);

  Frame out;
  out.image = Image(settings.width, settings.height);
  std::vector<float> rows(out.image.rgba.size());
  glPixelStorei(GL_PACK_ALIGNMENT, 4);
  glReadPixels(0, 0, settings.width, settings.height, GL_RGBA, GL_FLOAT, rows.data());
  const std::size_t rowFloats = std::size_t(settings.width) * 4;
  for (int y = 0; y < settings.height; ++y)  // GL rows start at the bottom
    std::memcpy(out.image.rgba.data() + std::size_t(y) * rowFloats,
                rows.data() + std::size_t(settings.height - 1 - y) * rowFloats,
                rowFloats * sizeof(float));
  GLuint counters[2] = {0, 0};
  glGetNamedBufferSubData(counterBuffer, 0, sizeof(counters), counters);
  glBindFramebuffer(GL_FRAMEBUFFER, 0);

  const PageTableCounters after = pageTable.counters();
  stats.hits = after.hits - before.hits;
  stats.misses = after.misses - before.misses;
  stats.uploads = after.uploads - before.uploads;
  stats.evictions = after.evictions - before.evictions;
  stats.residentSlots = after.resident;
  stats.slotCount = pageTable.slotCount();
  stats.cacheHitRate =
      stats.hits + stats.misses > 0 ? double(stats.hits) / double(stats.hits + stats.misses) : 1.0;
  stats.completeness =
      stats.bricksWanted > 0 ? double(stats.bricksResident) / double(stats.bricksWanted) : 1.0;
  stats.totalLoadErrors = totalLoadErrors;
  stats.samples = counters[0];
  stats.rays = counters[1];
  stats.samplesPerRay = stats.rays > 0 ? double(stats.samples) / double(stats.rays) : 0.0;
  stats.ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  out.stats = std::move(stats);
  return out;
}

Renderer::Renderer(GlContext& context, std::shared_ptr<const brickstore::Store> store,
                   const codec::CodecRegistry& codecs, const RendererOptions& options)
    : impl_(std::make_unique<Impl>(context, std::move(store), codecs, options)) {
  context.makeCurrent();
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  impl_->createAtlas();
  impl_->createPipeline();
}

Renderer::~Renderer() = default;

Frame Renderer::render(const Camera& camera, const TransferFunction& tf,
                       const RenderSettings& settings) {
  return impl_->render(camera, tf, settings);
}

const PageTable& Renderer::pageTable() const {
  return impl_->pageTable;
}
std::uint32_t Renderer::slotCount() const {
  return impl_->pageTable.slotCount();
}
std::uint64_t Renderer::atlasBytes() const {
  return impl_->atlasBytes();
}

}  // namespace volstream::render
