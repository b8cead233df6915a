// `volstream`: the one command-line tool (import-info, phantom, build, info,
// verify, extract, render, serve, bench).
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <vector>

#include <fmt/format.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <CLI/CLI.hpp>

#include <volstream/brickstore/errc.h>

#include "commands.h"

int main(int argc, char** argv) {
  // Logs go to stderr: stdout carries results (and serve's URL on its first line).
  spdlog::set_default_logger(spdlog::stderr_color_mt("volstream"));
  CLI::App app{"volstream: out-of-core volume brick store and streaming render server"};
  app.set_version_flag("--version", std::string("volstream ") + VS_VERSION);
  app.require_subcommand(1);
  // Defaults from a TOML file ([subcommand] sections, keys = long option
  // names; config/volstream.toml documents every one); the command line wins.
  const char* configFromEnv = std::getenv("VOLSTREAM_CONFIG");
  app.set_config("--config", configFromEnv ? configFromEnv : "",
                 "Read option defaults from a TOML file (e.g. config/volstream.toml; default: "
                 "$VOLSTREAM_CONFIG)",
                 configFromEnv != nullptr);
  app.allow_config_extras(CLI::config_extras_mode::error);
  // `volstream serve STORE --config FILE`: options of the top level (--config)
  // are accepted after the subcommand too.
  app.fallthrough();
  app.failure_message([](const CLI::App*, const CLI::Error& e) {
    return fmt::format("error: {} (run with --help for usage)\n", e.what());
  });

  const std::vector<volstream::app::Command> commands = {
      volstream::app::addImportInfoCommand(app), volstream::app::addPhantomCommand(app),
      volstream::app::addBuildCommand(app),      volstream::app::addInfoCommand(app),
      volstream::app::addVerifyCommand(app),     volstream::app::addExtractCommand(app),
      volstream::app::addRenderCommand(app),     volstream::app::addServeCommand(app),
      volstream::app::addBenchCommand(app),
  };

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    for (const auto& command : commands)
      if (command.cli->parsed()) return command.run();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
