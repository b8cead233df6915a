// Registration of each `volstream` subcommand on the top-level CLI11 app.
#pragma once

#include <functional>

#include <CLI/CLI.hpp>

namespace volstream::app {

/// A registered subcommand and the action main() runs when it was chosen; the
/// action returns the process exit status and may throw (main prints "error: ...").
struct Command {
  CLI::App* cli = nullptr;
  std::function<int()> run;
};

Command addImportInfoCommand(CLI::App& app);
Command addPhantomCommand(CLI::App& app);
Command addBuildCommand(CLI::App& app);
Command addInfoCommand(CLI::App& app);
Command addVerifyCommand(CLI::App& app);
Command addExtractCommand(CLI::App& app);
Command addRenderCommand(CLI::App& app);
Command addServeCommand(CLI::App& app);
Command addBenchCommand(CLI::App& app);

}  // namespace volstream::app
