// volstream-client: a command-line viewer for a volstream server. Lists the
// datasets, orbits a camera around one saving the final frames, or measures
// the server (latency to the first and the final frame, frame rate, sizes).
#include <cstdio>
#include <exception>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <CLI/CLI.hpp>

#include "client_commands.h"
#include "client_error.h"

namespace {

constexpr const char* kFooter = R"(Modes:
  (default)      connect, hello, list; print one line per dataset: NAME DIMS TYPE LEVELS
                 (e.g. "shepp-logan 64x64x64 u8 2"). With --dataset: also open it and
                 wait for the final frame of its default view (saved with --out).
  --orbit N      open --dataset (default: the first listed), send N cameras on an orbit
                 (eye on a circle about the world z axis through the volume centre, 20
                 degrees elevation, the bounding sphere filling a 40 degree fov) and wait
                 for the final frame of each; one line per view.
  --bench        open the dataset, rotate continuously for --seconds (a camera every 33
                 ms), then --still-views still cameras waiting for each final frame;
                 prints a table, or with --json one object with frames, fps,
                 bytes_per_frame, first_frame_ms_p50/p99, converged_ms_p50/p99,
                 encode_ms_p50, render_ms_p50 and per-phase details. first_frame: camera
                 sent -> first frame with its request_id (both phases); converged: camera
                 sent -> final frame with it (still phase); frames/fps/bytes_per_frame:
                 rotation phase.
Every frame received is acknowledged. --size, --tf and --mode are sent right after open.
--out DIR writes each final frame as DIR/frame_0000.png (.jpg for JPEG; the payload as
received) and DIR/frames.json (header fields and latencies per frame).
Errors: exit status 1 and one "error: ..." line on stderr (server errors with their
code, e.g. "error: server error bad_name: ..."); 2 for a bad command line.

Examples:
  volstream-client http://127.0.0.1:8080/?token=abc
  volstream-client ws://127.0.0.1:8080/ws --orbit 8 --size 512 512 --out /tmp/orbit
  volstream-client http://127.0.0.1:8080/ --bench --seconds 5 --json)";

}  // namespace

int main(int argc, char** argv) {
  using volstream::client::ClientOptions;
  ClientOptions o;
  CLI::App app{"volstream-client: command-line viewer and benchmark for a volstream server",
               "volstream-client"};
  app.footer(kFooter);
  app.add_option("url", o.url,
                 "the URL the server printed: http://HOST:PORT/[?token=T] (the page) or "
                 "ws://HOST:PORT/ws")
      ->required();
  app.add_option("--token", o.token, "access token (overrides the URL's ?token=)");
  app.add_option("--dataset", o.dataset, "dataset to open (default: the first listed)");
  auto* orbit = app.add_option("--orbit", o.orbit, "orbit with N views, wait for each final frame")
                    ->check(CLI::Range(1, 100000));
  std::vector<int> size;
  app.add_option("--size", size, "3D view size in pixels (sent as resize after open)")
      ->expected(2)
      ->type_name("W H")
      ->check(CLI::Range(1, 65535));
  app.add_option("--out", o.outDir, "save final frames and frames.json into DIR")->type_name("DIR");
  auto* bench = app.add_flag("--bench", o.bench, "benchmark: rotation, then still cameras");
  app.add_option("--seconds", o.seconds, "--bench rotation time in seconds")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 3600.0));
  app.add_option("--still-views", o.stillViews, "--bench still-camera measurements")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  app.add_flag("--json", o.json, "print one JSON object instead of text");
  app.add_option("--tf", o.tfPreset, "transfer-function preset to select after open")
      ->type_name("PRESET");
  app.add_option("--mode", o.mode, "compositing mode sent after open")
      ->check(CLI::IsMember({"dvr", "mip", "iso"}));
  app.add_option("--timeout", o.timeoutSeconds,
                 "seconds to wait for the connection, each reply and each final frame")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 86400.0));
  app.add_option("--reconnect", o.reconnectSeconds,
                 "--orbit: after a lost connection (server restarted, network gone), retry for "
                 "up to S seconds with back-off and repeat the broken-off view; 0: fail at once")
      ->type_name("S")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 86400.0));
  orbit->excludes(bench);

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::fprintf(stderr, "error: %s (see --help)\n", e.what());
    return 2;
  }
  if (!size.empty()) o.size = std::pair{size[0], size[1]};

  try {
    return volstream::client::runClient(o);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
}
