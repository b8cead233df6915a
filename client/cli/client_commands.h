// What volstream-client does, given its parsed command line.
#pragma once

#include <optional>
#include <string>
#include <utility>

namespace volstream::client {

struct ClientOptions {
  std::string url;
  std::string token;    ///< overrides the URL's ?token=
  std::string dataset;  ///< empty: the first one the server lists
  int orbit = 0;        ///< > 0: that many orbit views
  std::optional<std::pair<int, int>> size;
  std::string outDir;
  bool bench = false;
  double seconds = 5;   ///< --bench rotation time
  int stillViews = 10;  ///< --bench still-camera measurements
  bool json = false;
  std::string tfPreset;
  std::string mode;  ///< "dvr", "mip", "iso" or empty
  double timeoutSeconds = 30;
  /// Orbit and list: after a lost connection, retry for up to this long
  /// (exponential back-off) and go on where it broke off; 0: fail at once.
  double reconnectSeconds = 30;
};

/// Runs the command; returns the process exit code. Throws ClientError (and
/// ServerError) for every failure, which main() prints as one line.
int runClient(const ClientOptions& options);

}  // namespace volstream::client
