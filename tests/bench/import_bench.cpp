// import_bench: slab-reading throughput of each importer against a plain read()
// of the same file bytes from the page cache, and peak RSS while streaming a
// 1024^3 phantom. Prints a table; not a test.
//
//   ./build/tests/bench/import_bench [--dims X Y Z] [--phantom-edge N] [--dir DIR]
#include <fcntl.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <OpenImageIO/imageio.h>
#include <fmt/format.h>

#include <volstream/brickstore/importer.h>
#include <volstream/brickstore/phantom.h>

#include "bench_support.h"

namespace bs = volstream::brickstore;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double seconds(Clock::time_point a) {
  return std::chrono::duration<double>(Clock::now() - a).count();
}

using volstream::testing::peakRssBytes;

// Plain read() of every file into one reused 8 MiB buffer: the page-cache floor.
double plainReadSeconds(const std::vector<std::string>& files, std::uint64_t* bytes) {
  std::vector<char> buf(8 << 20);
  *bytes = 0;
  const auto t = Clock::now();
  for (const auto& f : files) {
    const int fd = ::open(f.c_str(), O_RDONLY);
    if (fd < 0) throw std::runtime_error("cannot open " + f);
    ssize_t n;
    while ((n = ::read(fd, buf.data(), buf.size())) > 0) *bytes += std::uint64_t(n);
    ::close(fd);
  }
  return seconds(t);
}

double slabReadSeconds(const std::string& input, const bs::ImportOptions& options) {
  const auto registry = bs::ImporterRegistry::withBuiltins();
  const auto t = Clock::now();
  auto source = registry.open(input, options);
  std::uint64_t checksum = 0;
  bs::forEachSlab(*source, 16u << 20, [&](std::uint64_t, std::uint64_t, auto bytes) {
    checksum += std::uint64_t(bytes[bytes.size() / 2]);
  });
  const double s = seconds(t);
  if (checksum == 0xFFFFFFFFFFFFFFFFull) std::puts("");  // keep the reads observable
  return s;
}

template <typename F>
double median(int repeats, F&& f) {
  std::vector<double> v;
  for (int i = 0; i < repeats; ++i) v.push_back(f());
  return volstream::testing::median(std::move(v));
}

}  // namespace

int main(int argc, char** argv) {
  bs::Dims dims{512, 512, 256};
  std::uint64_t phantomEdge = 1024;
  fs::path dir = fs::temp_directory_path() / "volstream-import-bench";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--dims" && i + 3 < argc) {
      dims = {std::stoull(argv[i + 1]), std::stoull(argv[i + 2]), std::stoull(argv[i + 3])};
      i += 3;
    } else if (a == "--phantom-edge" && i + 1 < argc) {
      phantomEdge = std::stoull(argv[++i]);
    } else if (a == "--dir" && i + 1 < argc) {
      dir = argv[++i];
    } else {
      fmt::print(stderr, "usage: import_bench [--dims X Y Z] [--phantom-edge N] [--dir DIR]\n");
      return 2;
    }
  }

  // 1. Peak RSS while streaming a large phantom (first, before anything else grows RSS).
  {
    const auto t = Clock::now();
    auto src = bs::makePhantomSource({bs::PhantomKind::kSheppLogan,
                                      {phantomEdge, phantomEdge, phantomEdge},
                                      bs::VoxelType::kU8});
    std::uint64_t nonzero = 0;
    bs::forEachSlab(*src, 16u << 20, [&](std::uint64_t, std::uint64_t, auto bytes) {
      nonzero += bytes[bytes.size() / 3] != std::byte{0};
    });
    const double s = seconds(t);
    fmt::print(
        "streamed phantom:shepp-logan:{0}x{0}x{0}:u8 ({1:.0f} MB) in {2:.1f} s "
        "({3:.0f} MB/s), peak RSS {4:.1f} MB (limit 256 MB: {5})\n",
        phantomEdge, double(src->desc().totalBytes()) / 1e6, s,
        double(src->desc().totalBytes()) / 1e6 / s, double(peakRssBytes()) / 1e6,
        peakRssBytes() < (256ull << 20) ? "ok" : "EXCEEDED");
  }

  // 2. Test data: one phantom written as raw, .nii.gz and a TIFF stack.
  fs::create_directories(dir);
  // Marschner-Lobb: smooth but not piecewise constant, so gzip has real work.
  const bs::PhantomSpec spec{bs::PhantomKind::kMarschnerLobb, dims, bs::VoxelType::kU16};
  auto src = bs::makePhantomSource(spec);
  const std::uint64_t volumeBytes = src->desc().totalBytes();
  const std::string raw = (dir / "volume.raw").string();
  const std::string gz = (dir / "volume.nii.gz").string();
  const fs::path stackDir = dir / "stack";
  fs::create_directories(stackDir);
  {
    std::ofstream rawOut(raw, std::ios::binary);
    gzFile gzOut = gzopen(gz.c_str(), "wb6");
    // Minimal NIfTI-1 single-file header (348 bytes + 4 extension bytes).
    std::vector<char> hdr(352, 0);
    auto put32 = [&](int off, std::int32_t v) { std::memcpy(&hdr[off], &v, 4); };
    auto put16 = [&](int off, std::int16_t v) { std::memcpy(&hdr[off], &v, 2); };
    auto putF = [&](int off, float v) { std::memcpy(&hdr[off], &v, 4); };
    put32(0, 348);
    const std::int16_t dim[8] = {
        3, std::int16_t(dims.x), std::int16_t(dims.y), std::int16_t(dims.z), 1, 1, 1, 1};
    std::memcpy(&hdr[40], dim, sizeof dim);
    put16(70, 512);  // NIFTI_TYPE_UINT16
    put16(72, 16);
    for (int k = 0; k < 4; ++k) putF(76 + 4 * k, 1.0f);
    putF(108, 352.0f);
    putF(112, 1.0f);
    std::memcpy(&hdr[344], "n+1\0", 4);
    gzwrite(gzOut, hdr.data(), unsigned(hdr.size()));
    std::uint64_t z = 0;
    bs::forEachSlab(*src, 16u << 20, [&](std::uint64_t z0, std::uint64_t count, auto bytes) {
      rawOut.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
      gzwrite(gzOut, bytes.data(), unsigned(bytes.size()));
      for (std::uint64_t s = 0; s < count; ++s, ++z) {
        const auto name = (stackDir / fmt::format("slice_{:04d}.tif", z0 + s)).string();
        auto out = OIIO::ImageOutput::create(name);
        OIIO::ImageSpec ispec(int(dims.x), int(dims.y), 1, OIIO::TypeDesc::UINT16);
        ispec.attribute("compression", "none");
        out->open(name, ispec);
        out->write_image(OIIO::TypeDesc::UINT16, bytes.data() + s * src->desc().sliceBytes());
        out->close();
      }
    });
    gzclose(gzOut);
  }
  std::vector<std::string> slices;
  for (const auto& e : fs::directory_iterator(stackDir)) slices.push_back(e.path().string());
  std::sort(slices.begin(), slices.end());

  bs::ImportOptions rawOptions;
  rawOptions.dims = dims;
  rawOptions.type = bs::VoxelType::kU16;

  // The floor every importer is compared with: read() of the same voxel bytes,
  // uncompressed, from the page cache.
  std::uint64_t rawBytes = 0;
  plainReadSeconds({raw}, &rawBytes);
  const double floorMBs =
      double(rawBytes) / 1e6 / median(3, [&] { return plainReadSeconds({raw}, &rawBytes); });
  fmt::print(
      "\nslab reading of {} ({:.0f} MB of voxels), 16 MiB slabs, median of 3, warm page cache\n",
      spec.toString(), double(volumeBytes) / 1e6);
  fmt::print("floor: read() of the {:.0f} MB raw file: {:.0f} MB/s\n", double(rawBytes) / 1e6,
             floorMBs);
  fmt::print("{:<30} {:>9} {:>14} {:>12}\n", "format", "file MB", "slabs MB/s", "vs floor");
  auto bench = [&](const std::string& name, const std::vector<std::string>& files,
                   const std::string& input, const bs::ImportOptions& o, std::uint64_t voxelBytes) {
    std::uint64_t fileBytes = 0;
    plainReadSeconds(files, &fileBytes);  // warm the page cache
    const double slab = median(3, [&] { return slabReadSeconds(input, o); });
    const double mbs = double(voxelBytes) / 1e6 / slab;
    fmt::print("{:<30} {:>9.1f} {:>14.0f} {:>11.3f}x\n", name, double(fileBytes) / 1e6, mbs,
               mbs / floorMBs);
  };
  bench("raw", {raw}, raw, rawOptions, volumeBytes);
  bench("nifti .nii.gz (zlib -6)", {gz}, gz, {}, volumeBytes);
  bench("tiff stack (uncompressed)", slices, (stackDir / "slice_%04d.tif").string(), {},
        volumeBytes);
  const std::string mri = "/usr/share/mricron/templates/ch2better.nii.gz";
  if (fs::exists(mri)) bench("ch2better.nii.gz (real, u8)", {mri}, mri, {}, 301ull * 370 * 316);
  fmt::print(
      "\nvs floor = importer MB/s of voxels / read() MB/s of the same voxels uncompressed "
      "(1.0 = as fast as the page cache; .nii.gz is bound by zlib inflate)\n");
  fs::remove_all(dir);
  return 0;
}
