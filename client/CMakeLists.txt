# The clients of the protocol: the web viewer (web/, static files the server
# serves) and volstream-client (cli/), which links only the protocol library —
# no render or brickstore code (DESIGN.md "Modules").
add_executable(volstream-client
  cli/client_commands.cpp
  cli/main.cpp
  cli/orbit.cpp
  cli/server_url.cpp
  cli/viewer_session.cpp
  cli/ws_connection.cpp
)
target_link_libraries(volstream-client PRIVATE volstream::protocol volstream::options
                      Boost::headers CLI11::CLI11 fmt::fmt Threads::Threads)
