// Shared pieces of the `volstream` subcommands: INPUT options, progress bar,
// number formatting.
#pragma once

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include <volstream/brickstore/importer.h>
#include <volstream/codec/codec.h>

namespace volstream::app {

/// Options every command that takes an INPUT accepts (the command-line contract:
/// a path, a raw file with --dims/--type[/--endian/--spacing], or phantom:KIND:XxYxZ[:TYPE]).
struct InputArgs {
  std::string input;
  std::vector<std::uint64_t> dims;
  std::string type;
  std::string endian = "little";
  std::vector<double> spacing;
  std::uint64_t headerBytes = 0;

  /// Adds INPUT and the raw-format options to `cmd`.
  void addTo(CLI::App& cmd);
  /// Validated ImportOptions; throws brickstore::Error(kInvalidArgument).
  brickstore::ImportOptions options() const;
};

/// Codec options: the named flags of the command-line contract (--level,
/// --max-error, --psnr, --codebook, --tolerance, --rate) and --param NAME=VALUE.
/// Each becomes a codec parameter; the codec rejects the ones it does not take.
struct CodecArgs {
  std::optional<std::string> level, maxError, psnr, codebook, tolerance, rate;
  std::vector<std::string> extra;

  void addTo(CLI::App& cmd);
  /// Throws brickstore::Error(kInvalidArgument) for a --param without '='.
  codec::CodecParams params() const;
};

/// A one-line progress bar with rate and ETA on stderr. Redraws at most 10 times
/// a second. When stderr is not a terminal it draws nothing, so that stderr of a
/// script or test holds only the "error: ..." line (the command's summary line on
/// stdout says what was done).
class ProgressBar {
 public:
  ProgressBar(std::string label, std::uint64_t total, std::string unit = "MB",
              double unitScale = 1e-6);
  ~ProgressBar();
  void update(std::uint64_t done);
  void finish();

 private:
  void draw(bool final);
  std::string label_, unit_;
  std::uint64_t total_, done_ = 0;
  double unitScale_;
  bool tty_, finished_ = false;
  std::chrono::steady_clock::time_point start_, lastDraw_;
};

/// "33.6 MiB".
std::string formatBytes(double bytes);
/// Peak resident set size of this process in bytes (VmHWM).
std::uint64_t peakRssBytes();
/// Seconds since this process started (exec, loading its libraries and their
/// initialisers included), at the 10 ms resolution of /proc; 0 if unknown.
double processAgeSeconds();

}  // namespace volstream::app
