// What `volstream bench report` draws: an RGBA8 canvas with lines, dots and a
// built-in 5x7 bitmap font, a scatter plot of speed against error with its
// Pareto front, and PNG output. Independent of the renderer.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace volstream::app {

using Rgba = std::array<std::uint8_t, 4>;

/// Straight (not premultiplied) RGBA8, row 0 at the top: what a PNG holds.
struct Canvas {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgba;

  Canvas(int w, int h, Rgba fill);
  /// Sets a pixel; coordinates outside the canvas are ignored.
  void set(int x, int y, Rgba c);
  void fillRect(int x0, int y0, int w, int h, Rgba c);
  /// A line of `thickness` pixels from (x0, y0) to (x1, y1).
  void line(int x0, int y0, int x1, int y1, Rgba c, int thickness = 1);
  void disc(int cx, int cy, int radius, Rgba c);
  /// Text in the built-in 5x7 font (digits, A-Z, lower case drawn as upper case,
  /// and " .,-+()/:%=<>[]_#"; other characters as a box), each font pixel
  /// `scale` pixels square, the top-left corner of the first glyph at (x, y).
  void text(int x, int y, std::string_view s, Rgba c, int scale = 1);
  /// Copies `src` with its top-left corner at (x, y), clipped.
  void paste(const Canvas& src, int x, int y);
};

/// Pixel width of `s` in the built-in font at `scale` (6 font pixels a glyph).
int textWidth(std::string_view s, int scale = 1);

struct PlotPoint {
  double x = 0, y = 0;  ///< both finite, or the point is not drawn
  std::string label;    ///< drawn beside the point
};

/// Indices of the points no other point dominates for "smaller x is better,
/// larger y is better" (a point is dominated when another has x <= and y >=,
/// one of them strictly), sorted by ascending x. Non-finite points are left out.
std::vector<std::size_t> paretoFront(const std::vector<PlotPoint>& points);

struct PlotLabels {
  std::string title, xAxis, yAxis;
};

/// A scatter plot of `points` on a width x height canvas: axes with ticks at
/// 1-2-5 steps and their values, the points labelled, and the Pareto front
/// (paretoFront) drawn red and joined by a polyline.
Canvas scatterPlot(const std::vector<PlotPoint>& points, const PlotLabels& labels, int width = 800,
                   int height = 560);

/// Writes `canvas` as an 8-bit RGBA PNG. Throws brickstore::Error(kIo) naming
/// the path when it cannot be written.
void writePng(const Canvas& canvas, const std::string& path);

}  // namespace volstream::app
