#include "bench_plot.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>

#include <fmt/format.h>

#include <volstream/render/png.h>

namespace volstream::app {
namespace {

// A 5x7 font: seven rows per glyph, bit 4 the leftmost pixel (the HD44780's
// character shapes, which stay legible at one pixel per font pixel).
constexpr std::string_view kGlyphs = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ.,-+()/:%=<>[]_# ";
constexpr std::uint8_t kFont[][7] = {
    {0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E},  // 0
    {0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E},  // 1
    {0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F},  // 2
    {0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E},  // 3
    {0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02},  // 4
    {0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E},  // 5
    {0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E},  // 6
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08},  // 7
    {0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E},  // 8
    {0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C},  // 9
    {0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11},  // A
    {0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E},  // B
    {0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E},  // C
    {0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C},  // D
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F},  // E
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10},  // F
    {0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F},  // G
    {0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11},  // H
    {0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E},  // I
    {0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C},  // J
    {0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11},  // K
    {0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F},  // L
    {0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11},  // M
    {0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11},  // N
    {0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E},  // O
    {0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10},  // P
    {0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D},  // Q
    {0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11},  // R
    {0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E},  // S
    {0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04},  // T
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E},  // U
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04},  // V
    {0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A},  // W
    {0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11},  // X
    {0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04},  // Y
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F},  // Z
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C},  // .
    {0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08},  // ,
    {0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00},  // -
    {0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00},  // +
    {0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02},  // (
    {0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08},  // )
    {0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00},  // /
    {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00},  // :
    {0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03},  // %
    {0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00},  // =
    {0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02},  // <
    {0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08},  // >
    {0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E},  // [
    {0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E},  // ]
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F},  // _
    {0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A},  // #
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // space
};
static_assert(std::size(kFont) == kGlyphs.size());
constexpr std::uint8_t kUnknownGlyph[7] = {0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F};
constexpr int kAdvance = 6;  // 5 pixels and one of space

const std::uint8_t* glyph(char ch) {
  if (ch >= 'a' && ch <= 'z') ch = char(ch - 'a' + 'A');
  const auto i = kGlyphs.find(ch);
  return i == std::string_view::npos ? kUnknownGlyph : kFont[i];
}

// Tick positions at a 1-2-5 step that gives about `target` intervals over [lo, hi].
std::vector<double> niceTicks(double lo, double hi, int target) {
  const double raw = (hi - lo) / target;
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  double step = magnitude;
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * magnitude >= raw) {
      step = m * magnitude;
      break;
    }
  std::vector<double> ticks;
  for (double t = std::ceil(lo / step) * step; t <= hi + step * 1e-9; t += step)
    ticks.push_back(std::abs(t) < step * 1e-9 ? 0.0 : t);
  return ticks;
}

std::string tickLabel(double v, double step) {
  const int decimals = step >= 1 ? 0 : int(std::ceil(-std::log10(step) - 1e-9));
  return fmt::format("{:.{}f}", v, decimals);
}

}  // namespace

Canvas::Canvas(int w, int h, Rgba fill) : width(w), height(h), rgba(std::size_t(w) * h * 4) {
  for (std::size_t i = 0; i < rgba.size(); i += 4) std::copy(fill.begin(), fill.end(), &rgba[i]);
}

void Canvas::set(int x, int y, Rgba c) {
  if (x < 0 || y < 0 || x >= width || y >= height) return;
  std::copy(c.begin(), c.end(), &rgba[(std::size_t(y) * width + x) * 4]);
}

void Canvas::fillRect(int x0, int y0, int w, int h, Rgba c) {
  for (int y = y0; y < y0 + h; ++y)
    for (int x = x0; x < x0 + w; ++x) set(x, y, c);
}

void Canvas::line(int x0, int y0, int x1, int y1, Rgba c, int thickness) {
  // Bresenham; each point a thickness x thickness square.
  const int dx = std::abs(x1 - x0), dy = -std::abs(y1 - y0);
  const int sx = x0 < x1 ? 1 : -1, sy = y0 < y1 ? 1 : -1;
  const int off = (thickness - 1) / 2;
  for (int err = dx + dy;;) {
    fillRect(x0 - off, y0 - off, thickness, thickness, c);
    if (x0 == x1 && y0 == y1) break;
    const int e2 = 2 * err;
    if (e2 >= dy) err += dy, x0 += sx;
    if (e2 <= dx) err += dx, y0 += sy;
  }
}

void Canvas::disc(int cx, int cy, int radius, Rgba c) {
  for (int y = -radius; y <= radius; ++y)
    for (int x = -radius; x <= radius; ++x)
      if (x * x + y * y <= radius * radius) set(cx + x, cy + y, c);
}

void Canvas::text(int x, int y, std::string_view s, Rgba c, int scale) {
  for (const char ch : s) {
    const std::uint8_t* rows = glyph(ch);
    for (int row = 0; row < 7; ++row)
      for (int col = 0; col < 5; ++col)
        if (rows[row] & (0x10 >> col)) fillRect(x + col * scale, y + row * scale, scale, scale, c);
    x += kAdvance * scale;
  }
}

void Canvas::paste(const Canvas& src, int x, int y) {
  for (int sy = 0; sy < src.height; ++sy)
    for (int sx = 0; sx < src.width; ++sx) {
      const std::uint8_t* p = &src.rgba[(std::size_t(sy) * src.width + sx) * 4];
      set(x + sx, y + sy, {p[0], p[1], p[2], p[3]});
    }
}

int textWidth(std::string_view s, int scale) {
  return int(s.size()) * kAdvance * scale - (s.empty() ? 0 : scale);
}

std::vector<std::size_t> paretoFront(const std::vector<PlotPoint>& points) {
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < points.size(); ++i)
    if (std::isfinite(points[i].x) && std::isfinite(points[i].y)) order.push_back(i);
  // By ascending x, ties by descending y: a point is on the front when its y
  // beats every point before it (those are at least as fast).
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return points[a].x != points[b].x ? points[a].x < points[b].x : points[a].y > points[b].y;
  });
  // Equal points do not dominate each other: both are on the front.
  std::vector<std::size_t> front;
  double best = -std::numeric_limits<double>::infinity();
  for (std::size_t i : order) {
    const bool twin = !front.empty() && points[front.back()].x == points[i].x &&
                      points[front.back()].y == points[i].y;
    if (points[i].y > best || twin) {
      front.push_back(i);
      best = points[i].y;
    }
  }
  return front;
}

Canvas scatterPlot(const std::vector<PlotPoint>& points, const PlotLabels& labels, int width,
                   int height) {
  constexpr Rgba kWhite{255, 255, 255, 255}, kBlack{0, 0, 0, 255}, kGrid{225, 225, 225, 255},
      kPoint{70, 110, 180, 255}, kFront{210, 40, 40, 255}, kLabel{60, 60, 60, 255};
  Canvas c(width, height, kWhite);
  const int left = 70, right = 24, top = 44, bottom = 52;
  const int plotW = width - left - right, plotH = height - top - bottom;
  c.text((width - textWidth(labels.title, 2)) / 2, 10, labels.title, kBlack, 2);

  double xlo = std::numeric_limits<double>::infinity(), xhi = -xlo, ylo = xlo, yhi = -xlo;
  for (const auto& p : points)
    if (std::isfinite(p.x) && std::isfinite(p.y)) {
      xlo = std::min(xlo, p.x), xhi = std::max(xhi, p.x);
      ylo = std::min(ylo, p.y), yhi = std::max(yhi, p.y);
    }
  if (!(xlo <= xhi)) xlo = 0, xhi = 1, ylo = 0, yhi = 1;
  // 8% padding on each side; a single value gets a unit range around it.
  auto pad = [](double& lo, double& hi) {
    const double span = hi > lo ? hi - lo : std::max(1.0, std::abs(lo) * 0.1);
    lo -= 0.08 * span, hi += 0.08 * span;
  };
  pad(xlo, xhi);
  pad(ylo, yhi);
  xlo = std::max(xlo, 0.0);  // frame times are positive
  auto px = [&](double x) { return left + int(std::lround((x - xlo) / (xhi - xlo) * plotW)); };
  auto py = [&](double y) {
    return top + plotH - int(std::lround((y - ylo) / (yhi - ylo) * plotH));
  };

  const auto xt = niceTicks(xlo, xhi, 8), yt = niceTicks(ylo, yhi, 6);
  const double xs = xt.size() > 1 ? xt[1] - xt[0] : 1, ys = yt.size() > 1 ? yt[1] - yt[0] : 1;
  for (double t : xt) {
    c.line(px(t), top, px(t), top + plotH, kGrid);
    c.line(px(t), top + plotH, px(t), top + plotH + 5, kBlack);
    const std::string s = tickLabel(t, xs);
    c.text(px(t) - textWidth(s) / 2, top + plotH + 9, s, kBlack);
  }
  for (double t : yt) {
    c.line(left, py(t), left + plotW, py(t), kGrid);
    c.line(left - 5, py(t), left, py(t), kBlack);
    const std::string s = tickLabel(t, ys);
    c.text(left - 9 - textWidth(s), py(t) - 3, s, kBlack);
  }
  c.line(left, top, left, top + plotH, kBlack, 2);
  c.line(left, top + plotH, left + plotW, top + plotH, kBlack, 2);
  c.text(left + (plotW - textWidth(labels.xAxis, 2)) / 2, height - 22, labels.xAxis, kBlack, 2);
  c.text(8, top - 18, labels.yAxis, kBlack, 2);

  const auto front = paretoFront(points);
  for (std::size_t i = 1; i < front.size(); ++i)
    c.line(px(points[front[i - 1]].x), py(points[front[i - 1]].y), px(points[front[i]].x),
           py(points[front[i]].y), kFront, 2);
  for (const auto& p : points)
    if (std::isfinite(p.x) && std::isfinite(p.y)) c.disc(px(p.x), py(p.y), 4, kPoint);
  for (std::size_t i : front) c.disc(px(points[i].x), py(points[i].y), 5, kFront);
  // Labels of points that land within a few pixels of each other are joined
  // ("1,2") and drawn once, beside the first.
  std::vector<bool> labelled(points.size(), false);
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (labelled[i] || !std::isfinite(points[i].x) || !std::isfinite(points[i].y)) continue;
    std::string label = points[i].label;
    for (std::size_t j = i + 1; j < points.size(); ++j)
      if (!labelled[j] && std::isfinite(points[j].x) && std::isfinite(points[j].y) &&
          std::abs(px(points[j].x) - px(points[i].x)) <= 8 &&
          std::abs(py(points[j].y) - py(points[i].y)) <= 6) {
        label += "," + points[j].label;
        labelled[j] = true;
      }
    c.text(px(points[i].x) + 7, py(points[i].y) - 9, label, kLabel);
  }
  const std::string legend = "RED: PARETO FRONT (FASTER OR MORE ACCURATE THAN ALL OTHERS)";
  c.fillRect(left + plotW - textWidth(legend) - 8, top + plotH - 16, textWidth(legend) + 6, 11,
             kWhite);
  c.text(left + plotW - textWidth(legend) - 5, top + plotH - 14, legend, kFront);
  return c;
}

void writePng(const Canvas& canvas, const std::string& path) {
  // Straight alpha (every pixel here is opaque anyway).
  render::writePngFile(path, canvas.rgba, canvas.width, canvas.height, 4);
}

}  // namespace volstream::app
