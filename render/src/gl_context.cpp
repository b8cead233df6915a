#include <volstream/render/gl_context.h>

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GL/glcorearb.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <mutex>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <volstream/render/errc.h>

namespace volstream::render {

std::string_view toString(EglPlatform platform) {
  switch (platform) {
    case EglPlatform::kAuto:
      return "auto";
    case EglPlatform::kSurfaceless:
      return "surfaceless";
    case EglPlatform::kDevice:
      return "device";
  }
  return "?";
}

int GlLimits::maxImageWidth() const {
  return std::min({maxTextureSize, maxViewportWidth, maxFramebufferWidth});
}
int GlLimits::maxImageHeight() const {
  return std::min({maxTextureSize, maxViewportHeight, maxFramebufferHeight});
}
std::string_view GlLimits::imageLimitName(bool width) const {
  const int edge = width ? maxImageWidth() : maxImageHeight();
  if (edge == maxTextureSize) return "GL_MAX_TEXTURE_SIZE";
  if (edge == (width ? maxViewportWidth : maxViewportHeight)) return "GL_MAX_VIEWPORT_DIMS";
  return width ? "GL_MAX_FRAMEBUFFER_WIDTH" : "GL_MAX_FRAMEBUFFER_HEIGHT";
}

namespace {

bool hasExtension(std::string_view name) {
  GLint count = 0;
  glGetIntegerv(GL_NUM_EXTENSIONS, &count);
  for (GLint i = 0; i < count; ++i) {
    const auto* e = reinterpret_cast<const char*>(glGetStringi(GL_EXTENSIONS, GLuint(i)));
    if (e && name == e) return true;
  }
  return false;
}

// MemTotal of /proc/meminfo in bytes (0 when unreadable).
std::uint64_t hostMemoryBytes() {
  std::ifstream meminfo("/proc/meminfo");
  std::string key, unit;
  std::uint64_t kib = 0;
  while (meminfo >> key >> kib >> unit)
    if (key == "MemTotal:") return kib * 1024;
  return 0;
}

GlLimits queryLimits(bool softwareGl) {
  GlLimits l;
  glGetIntegerv(GL_MAX_TEXTURE_SIZE, &l.maxTextureSize);
  glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &l.max3dTextureSize);
  GLint viewport[2] = {0, 0};
  glGetIntegerv(GL_MAX_VIEWPORT_DIMS, viewport);
  l.maxViewportWidth = viewport[0];
  l.maxViewportHeight = viewport[1];
  glGetIntegerv(GL_MAX_FRAMEBUFFER_WIDTH, &l.maxFramebufferWidth);
  glGetIntegerv(GL_MAX_FRAMEBUFFER_HEIGHT, &l.maxFramebufferHeight);
  // The extensions' enums (not in glcorearb.h); both report KiB.
  constexpr GLenum kNvxTotalAvailableMemory = 0x9048;
  constexpr GLenum kAtiTextureFreeMemory = 0x87FC;
  if (softwareGl) {
    // A software rasteriser's textures live in host memory (llvmpipe's
    // GL_NVX_gpu_memory_info reports a fixed 16 MiB, not its memory).
    l.gpuMemoryBytes = hostMemoryBytes();
    l.gpuMemorySource = "host memory, software GL";
  } else if (hasExtension("GL_NVX_gpu_memory_info")) {
    GLint kib = 0;
    glGetIntegerv(kNvxTotalAvailableMemory, &kib);
    l.gpuMemoryBytes = std::uint64_t(std::max(kib, 0)) * 1024;
    l.gpuMemorySource = "GL_NVX_gpu_memory_info";
  } else if (hasExtension("GL_ATI_meminfo")) {
    GLint info[4] = {0, 0, 0, 0};  // free, largest free block, aux free, aux largest
    glGetIntegerv(kAtiTextureFreeMemory, info);
    l.gpuMemoryBytes = std::uint64_t(std::max(info[0], 0)) * 1024;
    l.gpuMemorySource = "GL_ATI_meminfo";
  }
  if (l.gpuMemoryBytes == 0) l.gpuMemorySource.clear();
  return l;
}

}  // namespace

std::optional<EglPlatform> parseEglPlatform(std::string_view s) {
  if (s == "auto") return EglPlatform::kAuto;
  if (s == "surfaceless") return EglPlatform::kSurfaceless;
  if (s == "device") return EglPlatform::kDevice;
  return std::nullopt;
}

struct GlContext::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  std::string renderer, version, platform;
  GlLimits limits;
  bool debug = false;
  mutable std::mutex mutex;  // the debug callback may run on a driver thread
  std::vector<std::string> errors;
  std::size_t errorCount = 0;

  static void APIENTRY onDebugMessage(GLenum source, GLenum type, GLuint id, GLenum severity,
                                      GLsizei length, const GLchar* message, const void* user) {
    (void)source;
    (void)length;
    auto* self = static_cast<Impl*>(const_cast<void*>(user));
    if (type == GL_DEBUG_TYPE_ERROR) {
      std::lock_guard lock(self->mutex);
      self->errors.push_back(fmt::format("GL error {}: {}", id, message));
      ++self->errorCount;
      spdlog::error("GL debug: {}", message);
    } else if (severity != GL_DEBUG_SEVERITY_NOTIFICATION) {
      spdlog::debug("GL debug: {}", message);
    }
  }
};

namespace {

bool hasExtension(const char* list, const char* name) {
  if (!list) return false;
  const std::size_t n = std::strlen(name);
  for (const char* p = list; (p = std::strstr(p, name)) != nullptr; p += n)
    if ((p == list || p[-1] == ' ') && (p[n] == ' ' || p[n] == '\0')) return true;
  return false;
}

std::string eglErrorName(EGLint e) {
  switch (e) {
    case EGL_SUCCESS:
      return "EGL_SUCCESS";
    case EGL_NOT_INITIALIZED:
      return "EGL_NOT_INITIALIZED";
    case EGL_BAD_ACCESS:
      return "EGL_BAD_ACCESS";
    case EGL_BAD_ALLOC:
      return "EGL_BAD_ALLOC";
    case EGL_BAD_ATTRIBUTE:
      return "EGL_BAD_ATTRIBUTE";
    case EGL_BAD_CONFIG:
      return "EGL_BAD_CONFIG";
    case EGL_BAD_CONTEXT:
      return "EGL_BAD_CONTEXT";
    case EGL_BAD_DISPLAY:
      return "EGL_BAD_DISPLAY";
    case EGL_BAD_MATCH:
      return "EGL_BAD_MATCH";
    case EGL_BAD_PARAMETER:
      return "EGL_BAD_PARAMETER";
    default:
      return fmt::format("EGL error 0x{:x}", e);
  }
}

struct DisplayChoice {
  EGLDisplay display = EGL_NO_DISPLAY;
  std::string description;
};

// Tries to initialise `display`; on failure terminates it and notes why.
bool initialise(EGLDisplay display, const std::string& what, std::string& tried) {
  if (display == EGL_NO_DISPLAY) {
    tried += fmt::format("{}: no display ({}); ", what, eglErrorName(eglGetError()));
    return false;
  }
  EGLint major = 0, minor = 0;
  if (!eglInitialize(display, &major, &minor)) {
    tried += fmt::format("{}: eglInitialize failed ({}); ", what, eglErrorName(eglGetError()));
    return false;
  }
  return true;
}

DisplayChoice openSurfaceless(std::string& tried) {
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (!hasExtension(client, "EGL_MESA_platform_surfaceless")) {
    tried += "surfaceless: EGL_MESA_platform_surfaceless not offered; ";
    return {};
  }
  auto getPlatformDisplay = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
      eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (!getPlatformDisplay) {
    tried += "surfaceless: no eglGetPlatformDisplayEXT; ";
    return {};
  }
  EGLDisplay d = getPlatformDisplay(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
  if (!initialise(d, "surfaceless", tried)) return {};
  return {d, "surfaceless"};
}

// `hardwareOnly`: skip devices that advertise EGL_MESA_device_software.
DisplayChoice openDevice(int index, bool hardwareOnly, std::string& tried) {
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (!hasExtension(client, "EGL_EXT_device_enumeration") ||
      !hasExtension(client, "EGL_EXT_platform_device")) {
    tried += "device: EGL_EXT_device_enumeration/EGL_EXT_platform_device not offered; ";
    return {};
  }
  auto queryDevices =
      reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(eglGetProcAddress("eglQueryDevicesEXT"));
  auto queryDeviceString = reinterpret_cast<PFNEGLQUERYDEVICESTRINGEXTPROC>(
      eglGetProcAddress("eglQueryDeviceStringEXT"));
  auto getPlatformDisplay = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
      eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (!queryDevices || !queryDeviceString || !getPlatformDisplay) {
    tried += "device: EGL device entry points missing; ";
    return {};
  }
  constexpr EGLint kMaxDevices = 16;
  EGLDeviceEXT devices[kMaxDevices];
  EGLint count = 0;
  if (!queryDevices(kMaxDevices, devices, &count) || count == 0) {
    tried += "device: no EGL devices; ";
    return {};
  }
  for (EGLint i = 0; i < count; ++i) {
    if (index >= 0 && i != index) continue;
    const char* ext = queryDeviceString(devices[i], EGL_EXTENSIONS);
    const bool software = hasExtension(ext, "EGL_MESA_device_software");
    if (hardwareOnly && software) continue;
    EGLDisplay d = getPlatformDisplay(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr);
    const std::string what = fmt::format("device {}", i);
    if (initialise(d, what, tried)) return {d, what + (software ? " (software)" : "")};
  }
  if (index >= count)
    tried += fmt::format("device: index {} of {} devices; ", index, count);
  else if (hardwareOnly)
    tried += "device: no hardware EGL device; ";
  return {};
}

}  // namespace

GlContext::GlContext(const GlContextOptions& options) : impl_(std::make_unique<Impl>()) {
  EglPlatform platform = options.platform;
  if (platform == EglPlatform::kAuto) {
    if (const char* env = std::getenv("VOLSTREAM_EGL_PLATFORM")) {
      const auto parsed = parseEglPlatform(env);
      if (!parsed)
        throw Error(
            Errc::kInvalidArgument,
            fmt::format("VOLSTREAM_EGL_PLATFORM={} (accepted: auto, surfaceless, device)", env));
      platform = *parsed;
    }
  }
  std::string tried;
  DisplayChoice choice;
  switch (platform) {
    case EglPlatform::kSurfaceless:
      choice = openSurfaceless(tried);
      break;
    case EglPlatform::kDevice:
      choice = openDevice(options.deviceIndex, false, tried);
      break;
    case EglPlatform::kAuto:
      // A hardware device first: on a machine with both Mesa and NVIDIA, Mesa's
      // surfaceless platform would otherwise give llvmpipe.
      choice = openDevice(-1, true, tried);
      if (choice.display == EGL_NO_DISPLAY) choice = openSurfaceless(tried);
      if (choice.display == EGL_NO_DISPLAY) choice = openDevice(-1, false, tried);
      break;
  }
  if (choice.display == EGL_NO_DISPLAY)
    throw Error(
        Errc::kNoDisplay,
        fmt::format("no EGL display for OpenGL (platform {}): {}install Mesa's libegl1-mesa "
                    "(surfaceless, llvmpipe) or a GPU driver with EGL",
                    toString(platform), tried));
  impl_->display = choice.display;
  impl_->platform = choice.description;

  auto fail = [&](const std::string& why) {
    impl_->display = EGL_NO_DISPLAY;
    throw Error(Errc::kNoGl45,
                fmt::format("no OpenGL 4.5 core context on EGL {} ({}): {}", choice.description,
                            eglQueryString(choice.display, EGL_VENDOR), why));
  };
  if (!eglBindAPI(EGL_OPENGL_API))
    fail("eglBindAPI(EGL_OPENGL_API) failed: " + eglErrorName(eglGetError()));
  const char* displayExt = eglQueryString(impl_->display, EGL_EXTENSIONS);
  EGLConfig config = EGL_NO_CONFIG_KHR;
  if (!hasExtension(displayExt, "EGL_KHR_no_config_context")) {
    const EGLint attribs[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_SURFACE_TYPE,
                              EGL_PBUFFER_BIT, EGL_NONE};
    EGLint n = 0;
    if (!eglChooseConfig(impl_->display, attribs, &config, 1, &n) || n == 0)
      fail("no EGL config with EGL_OPENGL_BIT");
  }
  if (!hasExtension(displayExt, "EGL_KHR_surfaceless_context"))
    fail("EGL_KHR_surfaceless_context not offered");
  const EGLint contextAttribs[] = {EGL_CONTEXT_MAJOR_VERSION,
                                   4,
                                   EGL_CONTEXT_MINOR_VERSION,
                                   5,
                                   EGL_CONTEXT_OPENGL_PROFILE_MASK,
                                   EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                                   EGL_CONTEXT_OPENGL_DEBUG,
                                   options.debug ? EGL_TRUE : EGL_FALSE,
                                   EGL_NONE};
  impl_->context = eglCreateContext(impl_->display, config, EGL_NO_CONTEXT, contextAttribs);
  if (impl_->context == EGL_NO_CONTEXT)
    fail("eglCreateContext(4.5 core) failed: " + eglErrorName(eglGetError()));
  if (!eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, impl_->context)) {
    eglDestroyContext(impl_->display, impl_->context);
    impl_->context = EGL_NO_CONTEXT;
    fail("eglMakeCurrent failed: " + eglErrorName(eglGetError()));
  }
  GLint major = 0, minor = 0;
  glGetIntegerv(GL_MAJOR_VERSION, &major);
  glGetIntegerv(GL_MINOR_VERSION, &minor);
  const auto* rendererString = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
  const auto* versionString = reinterpret_cast<const char*>(glGetString(GL_VERSION));
  impl_->renderer = rendererString ? rendererString : "?";
  impl_->version = versionString ? versionString : "?";
  if (major * 10 + minor < 45) {
    eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    eglDestroyContext(impl_->display, impl_->context);
    impl_->context = EGL_NO_CONTEXT;
    fail(fmt::format("the driver gave OpenGL {}.{} ({})", major, minor, impl_->renderer));
  }
  impl_->limits = queryLimits(impl_->renderer.find("llvmpipe") != std::string::npos ||
                              impl_->renderer.find("softpipe") != std::string::npos);
  impl_->debug = options.debug;
  if (options.debug) {
    glEnable(GL_DEBUG_OUTPUT);
    // Synchronous: the callback runs inside the failing call, so a message can
    // be tied to the operation that caused it.
    glEnable(GL_DEBUG_OUTPUT_SYNCHRONOUS);
    glDebugMessageCallback(&Impl::onDebugMessage, impl_.get());
    glDebugMessageControl(GL_DONT_CARE, GL_DONT_CARE, GL_DONT_CARE, 0, nullptr, GL_TRUE);
  }
  spdlog::info("OpenGL {} on {} via EGL {}", impl_->version, impl_->renderer, impl_->platform);
}

GlContext::~GlContext() {
  if (impl_->display == EGL_NO_DISPLAY) return;
  if (impl_->debug) glDebugMessageCallback(nullptr, nullptr);
  eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  if (impl_->context != EGL_NO_CONTEXT) eglDestroyContext(impl_->display, impl_->context);
  // No eglTerminate: an EGL display is one per platform and device in the whole
  // process and termination is not reference counted, so terminating here would
  // pull the display from under any other GlContext alive on it.
}

void GlContext::makeCurrent() {
  if (!eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, impl_->context))
    throw Error(Errc::kGlError, "eglMakeCurrent failed: " + eglErrorName(eglGetError()));
}

const std::string& GlContext::renderer() const {
  return impl_->renderer;
}
const std::string& GlContext::version() const {
  return impl_->version;
}
const std::string& GlContext::platformDescription() const {
  return impl_->platform;
}
const GlLimits& GlContext::limits() const {
  return impl_->limits;
}
bool GlContext::debugEnabled() const {
  return impl_->debug;
}

std::vector<std::string> GlContext::takeDebugErrors() {
  std::lock_guard lock(impl_->mutex);
  return std::exchange(impl_->errors, {});
}

std::size_t GlContext::debugErrorCount() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->errorCount;
}

}  // namespace volstream::render
