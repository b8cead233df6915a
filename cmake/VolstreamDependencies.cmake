# All third-party dependencies, found once through imported targets.
# A missing one stops the configure with the Debian package that provides it
# (scripts/packages.txt lists them all; scripts/setup installs them).

macro(vs_require pkg debian)
  find_package(${pkg} ${ARGN} QUIET)
  if(NOT ${pkg}_FOUND)
    message(FATAL_ERROR "volstream: ${pkg} not found: install the Debian package '${debian}' "
                        "(or run scripts/setup, which installs everything in scripts/packages.txt)")
  endif()
endmacro()

vs_require(Threads libc6-dev)
vs_require(zstd libzstd-dev CONFIG)
vs_require(ZLIB zlib1g-dev)
vs_require(PkgConfig pkg-config)
pkg_check_modules(XXHASH QUIET IMPORTED_TARGET libxxhash)
if(NOT XXHASH_FOUND)
  message(FATAL_ERROR "volstream: libxxhash not found: install the Debian package 'libxxhash-dev'")
endif()
list(APPEND CMAKE_MODULE_PATH "/usr/lib/x86_64-linux-gnu/cmake/OpenVDB" "/usr/lib/cmake/OpenVDB")
vs_require(OpenVDB libopenvdb-dev)
vs_require(OpenImageIO libopenimageio-dev CONFIG)
# Debian's OpenImageIO config lists /usr/include/opencv4 as an interface include
# even though no OpenImageIO header needs OpenCV; drop include paths that do not
# exist rather than pull in libopencv-dev.
get_target_property(_vs_oiio_inc OpenImageIO::OpenImageIO INTERFACE_INCLUDE_DIRECTORIES)
set(_vs_oiio_kept)
foreach(_dir IN LISTS _vs_oiio_inc)
  if(EXISTS "${_dir}")
    list(APPEND _vs_oiio_kept "${_dir}")
  endif()
endforeach()
set_target_properties(OpenImageIO::OpenImageIO PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_vs_oiio_kept}")
vs_require(CLI11 libcli11-dev CONFIG)
vs_require(fmt libfmt-dev CONFIG)
vs_require(spdlog libspdlog-dev CONFIG)
vs_require(nlohmann_json nlohmann-json3-dev CONFIG)
vs_require(zfp libzfp-dev CONFIG)
# Stores read over HTTP(S) (brickstore/src/http_source.cpp).
vs_require(CURL libcurl4-openssl-dev)

if(VS_BUILD_SERVER)
  vs_require(Boost libboost-dev 1.74 CONFIG)
  # Frame encoding (server): JPEG through libjpeg-turbo; PNG frames and image
  # files (render) through libpng.
  pkg_check_modules(TURBOJPEG QUIET IMPORTED_TARGET libturbojpeg)
  if(NOT TURBOJPEG_FOUND)
    message(FATAL_ERROR "volstream: libturbojpeg not found: install the Debian package 'libturbojpeg0-dev'")
  endif()
  vs_require(PNG libpng-dev)
  set(OpenGL_GL_PREFERENCE GLVND)
  find_package(OpenGL QUIET COMPONENTS OpenGL EGL)
  if(NOT OpenGL_OpenGL_FOUND OR NOT OpenGL_EGL_FOUND)
    message(FATAL_ERROR "volstream: EGL/OpenGL not found: install the Debian packages 'libegl-dev libopengl-dev libegl1-mesa-dev'")
  endif()
endif()

if(VS_BUILD_TESTS)
  vs_require(GTest libgtest-dev CONFIG)
endif()
if(VS_BUILD_BENCH)
  vs_require(benchmark libbenchmark-dev CONFIG)
endif()
