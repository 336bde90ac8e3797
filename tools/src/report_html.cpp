// The report's page (see report_html.hpp): a template with the summary rows and the data
// filled in. The page needs no network and no other file; the plots beside it are only linked.
#include "report_html.hpp"

#include "commands.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <map>

namespace magarray::tool {

std::string html_escape(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string json_string(const std::string& s) {
  const std::string j =
      nlohmann::json(s).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string out;
  out.reserve(j.size());
  for (char c : j) {
    if (c == '<')
      out += "\\u003c";
    else if (c == '>')
      out += "\\u003e";
    else if (c == '&')
      out += "\\u0026";
    else
      out += c;
  }
  return out;
}

namespace {

std::string num(double v) { return std::isfinite(v) ? number_text(v) : "null"; }

std::string vectors(const std::vector<Eigen::Vector3d>& v) {
  std::string s = "[";
  for (std::size_t k = 0; k < v.size(); ++k)
    s += (k ? "," : "") + num(v[k](0)) + "," + num(v[k](1)) + "," + num(v[k](2));
  return s + "]";
}

template <class Array>
std::string numbers(const Array& a) {
  std::string s = "[";
  bool first = true;
  for (const auto v : a) {
    s += (first ? "" : ",") + num(static_cast<double>(v));
    first = false;
  }
  return s + "]";
}

/// The data the script draws, as one JSON object (keys in the order the script reads them).
std::string data_json(const HtmlReport& r) {
  std::string j = "{\"calibrated\":" + std::string(r.calibrated ? "true" : "false");
  j += ",\n\"log\":" + json_string(r.log) + ",\"calibration\":" + json_string(r.calibration);
  j += ",\"method\":" + json_string(r.method) + ",\"unit\":" + json_string(r.unit);
  j += ",\n\"F\":" + num(r.field_norm) + ",\"b\":" + numbers(r.b);
  const Eigen::Matrix<double, 3, 3, Eigen::RowMajor> e = r.ellipsoid;
  j += ",\"ellipsoid\":" + numbers(std::vector<double>(e.data(), e.data() + 9));
  j += ",\n\"samples\":" + std::to_string(r.samples) + ",\"stride\":" + std::to_string(r.stride);
  j += ",\n\"t\":" + (r.t.empty() ? std::string("null") : numbers(r.t));
  j += ",\n\"raw\":" + vectors(r.raw);
  j += ",\n\"cal\":" + (r.calibrated ? vectors(r.cal) : std::string("null"));
  j += ",\n\"coverage\":{\"bands\":" + std::to_string(DirectionCoverage::bands) +
       ",\"sectors\":" + std::to_string(DirectionCoverage::sectors) +
       ",\"share\":" + num(r.coverage_share) + ",\"count\":" + numbers(r.coverage) + "}";
  j += ",\n\"residual\":" + (r.calibrated ? numbers(r.residual) : std::string("null"));
  return j + "}";
}

// The page. @@NAME@@ marks where fill() puts the escaped text; the script draws the panels
// from the JSON in <script id="data"> and then checks what it drew.
constexpr const char* page_template = R"html(<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>magarray report: @@TITLE@@</title>
<style>
body { font: 13px/1.4 sans-serif; margin: 12px 16px; color: #222; background: #fff; }
h1 { font-size: 19px; margin: 0 0 2px; }
p.sub { color: #555; margin: 0 0 10px; word-break: break-all; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(540px, 1fr)); gap: 12px 14px; }
.panel { border: 1px solid #d8d8d8; border-radius: 4px; padding: 6px 10px 8px; min-width: 0; }
.panel.wide { grid-column: 1 / -1; }
.panel h2 { font-size: 14px; margin: 0 0 6px; }
p.cap { margin: 4px 0 0; color: #555; font-size: 12px; }
.clouds { display: flex; gap: 10px; }
.clouds canvas { flex: 1 1 0; min-width: 0; height: 380px; touch-action: none; cursor: grab;
  border: 1px solid #eee; }
svg { display: block; width: 100%; height: auto; }
svg text { font: 11px sans-serif; fill: #333; }
table.summary { border-collapse: collapse; width: 100%; }
table.summary td { border-top: 1px solid #eee; padding: 3px 6px; vertical-align: top; }
table.summary td.k { color: #555; white-space: nowrap; }
table.summary td.v { white-space: pre-line; word-break: break-word; }
td.mono { font-family: monospace; }
.pass { color: #1a7f37; } .warn { color: #9a6700; } .fail { color: #cf222e; }
footer { margin-top: 10px; color: #777; font-size: 11px; }
footer a { color: #557; }
</style>
</head>
<body>
<h1>magarray calibration report</h1>
<p class="sub">@@SUBTITLE@@</p>
<div class="grid">
<section class="panel" id="p-summary"><h2>Summary</h2>
<table class="summary" id="summary">@@ROWS@@</table></section>
<section class="panel" id="p-coverage"><h2 id="coverage-title">Direction coverage</h2>
<svg id="coverage" viewBox="0 0 600 292"></svg>
<p class="cap" id="coverage-cap"></p></section>
<section class="panel" id="p-clouds"><h2 id="clouds-title">Samples</h2>
<div class="clouds"><canvas id="raw3d"></canvas><canvas id="cal3d"></canvas></div>
<p class="cap" id="clouds-cap"></p></section>
<section class="panel" id="p-residual"><h2>Residual |m| &minus; F by direction</h2>
<svg id="residual" viewBox="0 0 600 292"></svg>
<p class="cap" id="residual-cap"></p></section>
<section class="panel" id="p-magnitude"><h2 id="magnitude-title">Magnitude over time</h2>
<svg id="magnitude" viewBox="0 0 600 292"></svg>
<p class="cap" id="magnitude-cap"></p></section>
</div>
<footer>Written by <code>magarray report</code>; self-contained (no network, no other file).
@@PLOTS@@ Self-check: <span id="selfcheck">not run (JavaScript off?)</span></footer>
<script type="application/json" id="data">@@DATA@@</script>
<script>
"use strict";
// Draws the panels from the JSON above, then checks that each drew something and says so in
// document.body.dataset.selfcheck ("pass" or "fail: ...") and in the footer.
const failures = [];
let data = null;
try {
  data = JSON.parse(document.getElementById("data").textContent);
} catch (e) {
  failures.push("data: " + e.message);
}
const NS = document.getElementById("coverage").namespaceURI;  // SVG's, from the page itself

function el(parent, tag, attrs, text) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  parent.appendChild(e);
  return e;
}
function fmt(v, digits) {
  if (v === null || !isFinite(v)) return "\u2013";
  return String(Number(v.toPrecision(digits || 4)));
}
function unitText() { return data.unit ? " " + data.unit : " (data units)"; }
function unitLabel() { return " (" + (data.unit || "data units") + ")"; }
function setText(id, text) { document.getElementById(id).textContent = text; }

// Colour ramps: sequential for counts (pale: few), diverging for residuals (blue below F).
const SEQ = [[255, 245, 170], [254, 190, 70], [80, 180, 190], [34, 94, 168], [10, 30, 90]];
const DIV = [[33, 102, 172], [120, 175, 215], [247, 247, 247], [240, 140, 100], [178, 24, 43]];
function ramp(stops, t) {
  t = Math.min(1, Math.max(0, t));
  const x = t * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(x)), f = x - i;
  const c = [0, 1, 2].map(k => Math.round(stops[i][k] + (stops[i + 1][k] - stops[i][k]) * f));
  return "rgb(" + c.join(",") + ")";
}

// [min, max] of an array (a loop: a long one overflows Math.min's arguments).
function range(a) {
  let lo = Infinity, hi = -Infinity;
  for (const v of a) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  return [lo, hi];
}

// "Nice" tick values covering lo..hi, about n of them.
function ticks(lo, hi, n) {
  const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw))), f = raw / mag;
  const step = (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag, out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step)
    out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

// ---- direction bin maps: coverage and residual ------------------------------------------
// The library's DirectionCoverage bins: band b (z = sin(elevation), equal area, b = 0 at
// z = -1) times sector s (azimuth atan2(y, x), s = 0 at -180 deg); value index b*sectors + s.
const MAP = { x0: 58, y0: 8, w: 408, h: 240 };
function hatch(svg) {
  const id = "hatch-" + svg.id;
  const p = el(el(svg, "defs", {}), "pattern", { id: id, width: 6, height: 6,
    patternUnits: "userSpaceOnUse", patternTransform: "rotate(45)" });
  el(p, "rect", { width: 6, height: 6, fill: "#e4e4e4" });
  el(p, "line", { x1: 1, y1: 0, x2: 1, y2: 6, stroke: "#9a9a9a", "stroke-width": 1.5 });
  return "url(#" + id + ")";
}
function binMap(svg, values, colour, tip) {
  const B = data.coverage.bands, S = data.coverage.sectors, m = MAP;
  const empty = hatch(svg), bw = m.w / S, bh = m.h / B;
  for (let b = 0; b < B; ++b) {
    for (let s = 0; s < S; ++s) {
      const v = values[b * S + s];
      const r = el(svg, "rect", { class: "bin", x: m.x0 + s * bw, y: m.y0 + (B - 1 - b) * bh,
        width: bw, height: bh, fill: v === null ? empty : colour(v), stroke: "#fff",
        "stroke-width": 0.6 });
      const az = -180 + (s + 0.5) * 360 / S, z = -1 + (b + 0.5) * 2 / B;
      el(r, "title", {}, "azimuth " + fmt(az, 4) + "\u00b0, z " + fmt(z, 3) + ": " + tip(b * S + s));
    }
  }
  el(svg, "rect", { x: m.x0, y: m.y0, width: m.w, height: m.h, fill: "none", stroke: "#777" });
  for (let a = -180; a <= 180; a += 45) {
    const x = m.x0 + (a + 180) / 360 * m.w;
    el(svg, "line", { x1: x, y1: m.y0 + m.h, x2: x, y2: m.y0 + m.h + 4, stroke: "#777" });
    el(svg, "text", { x: x, y: m.y0 + m.h + 16, "text-anchor": "middle" }, a + "\u00b0");
  }
  for (const z of [-1, -0.5, 0, 0.5, 1]) {
    const y = m.y0 + (1 - z) / 2 * m.h;
    el(svg, "line", { x1: m.x0 - 4, y1: y, x2: m.x0, y2: y, stroke: "#777" });
    el(svg, "text", { x: m.x0 - 7, y: y + 4, "text-anchor": "end" }, String(z));
  }
  el(svg, "text", { x: m.x0 + m.w / 2, y: m.y0 + m.h + 32, "text-anchor": "middle" },
    "azimuth atan2(y, x) of the calibrated field");
  el(svg, "text", { x: 14, y: m.y0 + m.h / 2, "text-anchor": "middle",
    transform: "rotate(-90 14 " + (m.y0 + m.h / 2) + ")" }, "z = sin(elevation)");
  return empty;
}
// A legend of swatches right of the map: [fill, label] pairs.
function legend(svg, title, entries) {
  const x = MAP.x0 + MAP.w + 16;
  el(svg, "text", { x: x, y: MAP.y0 + 10 }, title);
  entries.forEach((e, i) => {
    const y = MAP.y0 + 22 + i * 22;
    el(svg, "rect", { x: x, y: y, width: 18, height: 16, fill: e[0], stroke: "#999",
      "stroke-width": 0.6 });
    el(svg, "text", { x: x + 24, y: y + 12 }, e[1]);
  });
}

function drawCoverage() {
  const svg = document.getElementById("coverage"), c = data.coverage.count;
  const max = range(c)[1], visited = c.filter(v => v > 0).length;
  const t = v => (max > 1 ? Math.log(v) / Math.log(max) : 0);
  const colour = v => ramp(SEQ, t(v));
  const empty = binMap(svg, c.map(v => (v > 0 ? v : null)), colour,
    k => (c[k] === 0 ? "never visited" : c[k] === 1 ? "one sample" : c[k] + " samples"));
  const entries = [[empty, "never visited"], [colour(1), "1 sample"]];
  // A few counts between 2 and the most, spaced evenly on the log scale the colours use.
  let last = 1;
  for (const f of [0.25, 0.5, 0.75, 1]) {
    const v = Math.max(2, Math.round(Math.pow(max, f)));
    if (v > last && v <= max) entries.push([colour(v), v + (f === 1 ? " (most)" : "")]);
    last = Math.max(last, v);
  }
  legend(svg, "samples in bin", entries);
  setText("coverage-title", "Direction coverage: " + (100 * data.coverage.share).toFixed(1) +
    " % of " + c.length + " bins visited (" + visited + ")");
  setText("coverage-cap", "Each cell is one of the library's " + c.length + " equal-area " +
    "direction bins of the " + (data.calibrated ? "calibrated" : "provisionally calibrated") +
    " field, counting every sample used. Hatched grey: never visited; turn the board so the " +
    "field passes through them. Hover a cell for its count.");
}

function drawResidual() {
  const svg = document.getElementById("residual"), r = data.residual, c = data.coverage.count;
  let lim = 0;
  for (const v of r) if (v !== null) lim = Math.max(lim, Math.abs(v));
  if (!(lim > 0)) lim = 1;
  const colour = v => ramp(DIV, 0.5 + v / (2 * lim));
  const empty = binMap(svg, r, colour, k => (r[k] === null ? "no sample" :
    "mean |m| \u2212 F = " + fmt(r[k], 3) + unitText() + " over " + c[k] + " sample(s)"));
  const entries = [[empty, "no sample"]];
  for (const f of [1, 0.5, 0, -0.5, -1])
    entries.push([colour(f * lim), (f > 0 ? "+" : "") + fmt(f * lim, 2)]);
  legend(svg, "mean |m| \u2212 F" + (data.unit ? " (" + data.unit + ")" : ""), entries);
  setText("residual-cap", "Mean of |m| \u2212 F over the samples in each direction bin (all " +
    "samples), F = " + fmt(data.F, 6) + unitText() + ". Red: |m| above F, blue: below. A " +
    "pattern that follows the direction, not noise, points to a residual soft- or hard-iron " +
    "error or to a disturbance during part of the recording.");
}

// ---- magnitude over time ------------------------------------------------------------------
function drawMagnitude() {
  const svg = document.getElementById("magnitude");
  const v = data.calibrated ? data.cal : data.raw, n = v.length / 3;
  const xs = [], ys = [];
  for (let k = 0; k < n; ++k) {
    const x = data.t ? data.t[k] : k * data.stride;
    if (x === null) continue;
    xs.push(x);
    ys.push(Math.hypot(v[3 * k], v[3 * k + 1], v[3 * k + 2]));
  }
  const m = { x0: 66, y0: 24, w: 516, h: 210 };
  let [ylo, yhi] = range(ys);
  if (data.calibrated) { ylo = Math.min(ylo, data.F); yhi = Math.max(yhi, data.F); }
  const pad = 0.06 * (yhi - ylo || Math.abs(yhi) || 1);
  ylo -= pad; yhi += pad;
  let [xlo, xhi] = range(xs);
  if (!(xhi > xlo)) xhi = xlo + 1;
  const X = x => m.x0 + (x - xlo) / (xhi - xlo) * m.w, Y = y => m.y0 + (yhi - y) / (yhi - ylo) * m.h;
  for (const y of ticks(ylo, yhi, 5)) {
    el(svg, "line", { x1: m.x0, y1: Y(y), x2: m.x0 + m.w, y2: Y(y), stroke: "#eee" });
    el(svg, "text", { x: m.x0 - 6, y: Y(y) + 4, "text-anchor": "end" }, fmt(y, 4));
  }
  for (const x of ticks(xlo, xhi, 6)) {
    el(svg, "line", { x1: X(x), y1: m.y0, x2: X(x), y2: m.y0 + m.h, stroke: "#eee" });
    el(svg, "text", { x: X(x), y: m.y0 + m.h + 16, "text-anchor": "middle" }, fmt(x, 4));
  }
  el(svg, "rect", { x: m.x0, y: m.y0, width: m.w, height: m.h, fill: "none", stroke: "#777" });
  let pts = "";
  for (let k = 0; k < xs.length; ++k) pts += X(xs[k]).toFixed(1) + "," + Y(ys[k]).toFixed(1) + " ";
  el(svg, "polyline", { id: "magnitude-line", points: pts, fill: "none",
    stroke: data.calibrated ? "#1f77b4" : "#6a51a3", "stroke-width": 1 });
  const label = data.calibrated ? "calibrated |m|" : "raw |m\u0303|";
  // Legend above the plot: the line, and F dashed.
  el(svg, "line", { x1: m.x0, y1: 12, x2: m.x0 + 22, y2: 12, stroke: data.calibrated ? "#1f77b4" :
    "#6a51a3", "stroke-width": 2 });
  el(svg, "text", { x: m.x0 + 28, y: 16 }, label + " of the samples shown");
  if (data.calibrated) {
    el(svg, "line", { x1: m.x0, y1: Y(data.F), x2: m.x0 + m.w, y2: Y(data.F), stroke: "#d62728",
      "stroke-width": 1.5, "stroke-dasharray": "6 4" });
    el(svg, "line", { x1: m.x0 + 250, y1: 12, x2: m.x0 + 272, y2: 12, stroke: "#d62728",
      "stroke-width": 1.5, "stroke-dasharray": "6 4" });
    el(svg, "text", { x: m.x0 + 278, y: 16 }, "F = " + fmt(data.F, 6) + unitText());
  }
  el(svg, "text", { x: m.x0 + m.w / 2, y: m.y0 + m.h + 32, "text-anchor": "middle" },
    data.t ? "t" : "sample");
  el(svg, "text", { x: 14, y: m.y0 + m.h / 2, "text-anchor": "middle",
    transform: "rotate(-90 14 " + (m.y0 + m.h / 2) + ")" }, label + unitLabel());
  setText("magnitude-title", (data.calibrated ? "Calibrated magnitude |m|" :
    "Raw magnitude |m\u0303|") + " over " + (data.t ? "time" : "the samples"));
  setText("magnitude-cap", data.calibrated ?
    "|m| = |Cinv (m\u0303 \u2212 b)| of the samples shown; dashed: the field norm F. A step or " +
    "a drift marks a disturbance (a motor, current, metal nearby) or a sensor change." :
    "|m\u0303| of the raw samples shown (no calibration given: offsets included).");
}

// ---- 3-D clouds -------------------------------------------------------------------------------
// Orthographic view, z up; dragging turns every cloud (yaw about z, then pitch).
const view = { yaw: -0.8, pitch: 0.35 };
const clouds = [];

// Unit-sphere wireframe: parallels every 30 deg and meridians every 30 deg, as polylines.
function sphereLines() {
  const lines = [], N = 72;
  for (let lat = -60; lat <= 60; lat += 30) {
    const l = [], z = Math.sin(lat * Math.PI / 180), r = Math.cos(lat * Math.PI / 180);
    for (let i = 0; i <= N; ++i) {
      const a = 2 * Math.PI * i / N;
      l.push([r * Math.cos(a), r * Math.sin(a), z]);
    }
    lines.push(l);
  }
  for (let lon = 0; lon < 180; lon += 30) {
    const l = [], c = Math.cos(lon * Math.PI / 180), s = Math.sin(lon * Math.PI / 180);
    for (let i = 0; i <= N; ++i) {
      const a = 2 * Math.PI * i / N;
      l.push([Math.cos(a) * c, Math.cos(a) * s, Math.sin(a)]);
    }
    lines.push(l);
  }
  return lines;
}

// A cloud: flat xyz points, the centre it turns about, an optional wireframe (the unit
// sphere mapped by the 3x3 row-major matrix A about `centre`), a colour and a label.
function addCloud(id, pts, centre, A, rgb, label) {
  const wire = A ? sphereLines().map(l => l.map(u => [0, 1, 2].map(i =>
    A[3 * i] * u[0] + A[3 * i + 1] * u[1] + A[3 * i + 2] * u[2]))) : [];
  let radius = 0;
  for (let k = 0; k < pts.length; k += 3)
    radius = Math.max(radius, Math.hypot(pts[k] - centre[0], pts[k + 1] - centre[1],
      pts[k + 2] - centre[2]));
  for (const l of wire) for (const p of l) radius = Math.max(radius, Math.hypot(p[0], p[1], p[2]));
  clouds.push({ canvas: document.getElementById(id), pts, centre, wire, rgb, label,
    radius: radius || 1 });
}

function drawCloud(c) {
  const cv = c.canvas, dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth, h = cv.clientHeight;
  cv.width = Math.round(w * dpr);
  cv.height = Math.round(h * dpr);
  const g = cv.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.fillStyle = "#fff";
  g.fillRect(0, 0, w, h);
  const s = 0.43 * Math.min(w, h) / c.radius;
  const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw);
  const cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
  // Screen position and depth (positive: behind the centre) of a point relative to the centre.
  const proj = (x, y, z) => {
    const x1 = cy * x - sy * y, y1 = sy * x + cy * y;
    return [w / 2 + s * x1, h / 2 + 10 - s * (sp * y1 + cp * z), cp * y1 - sp * z];
  };
  const segments = (back) => {
    g.strokeStyle = back ? "rgba(214,39,40,0.22)" : "rgba(214,39,40,0.75)";
    g.lineWidth = 1;
    g.beginPath();
    for (const l of c.wire) {
      for (let i = 1; i < l.length; ++i) {
        const a = proj(l[i - 1][0], l[i - 1][1], l[i - 1][2]), b = proj(l[i][0], l[i][1], l[i][2]);
        if ((a[2] + b[2] > 0) !== back) continue;
        g.moveTo(a[0], a[1]);
        g.lineTo(b[0], b[1]);
      }
    }
    g.stroke();
  };
  segments(true);
  // Points far to near, the far ones paler: the depth cue of the cloud.
  const p = [];
  for (let k = 0; k < c.pts.length; k += 3)
    p.push(proj(c.pts[k] - c.centre[0], c.pts[k + 1] - c.centre[1], c.pts[k + 2] - c.centre[2]));
  p.sort((a, b) => b[2] - a[2]);
  for (const q of p) {
    const f = 0.6 * Math.min(1, Math.max(0, (q[2] / c.radius + 1) / 2));
    g.fillStyle = "rgb(" + c.rgb.map(v => Math.round(v + (255 - v) * f)).join(",") + ")";
    g.fillRect(q[0] - 1.5, q[1] - 1.5, 3, 3);
  }
  segments(false);
  // Axis triad, bottom left.
  const o = [34, h - 34];
  [["x", "#d62728", [1, 0, 0]], ["y", "#2ca02c", [0, 1, 0]], ["z", "#1f77b4", [0, 0, 1]]].forEach(a => {
    const q = proj(a[2][0], a[2][1], a[2][2]), dx = (q[0] - w / 2) / s, dy = (q[1] - h / 2 - 10) / s;
    g.strokeStyle = a[1];
    g.fillStyle = a[1];
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(o[0], o[1]);
    g.lineTo(o[0] + 22 * dx, o[1] + 22 * dy);
    g.stroke();
    g.font = "12px sans-serif";
    g.fillText(a[0], o[0] + 29 * dx - 3, o[1] + 29 * dy + 4);
  });
  g.fillStyle = "#333";
  g.font = "12px sans-serif";
  g.fillText(c.label, 8, 16);
}
function drawClouds() { for (const c of clouds) drawCloud(c); }

function setupClouds() {
  const n = data.raw.length / 3, shown = n + " of " + data.samples + " samples shown" +
    (data.stride > 1 ? " (one in " + data.stride + ")" : "");
  if (data.calibrated) {
    addCloud("raw3d", data.raw, data.b, data.ellipsoid, [31, 119, 180],
      "raw m\u0303" + unitLabel() + " and the fitted ellipsoid");
    addCloud("cal3d", data.cal, [0, 0, 0], [data.F, 0, 0, 0, data.F, 0, 0, 0, data.F],
      [44, 160, 44], "calibrated m" + unitLabel() + " and the sphere of radius F");
    document.getElementById("p-clouds").classList.add("wide");
    setText("clouds-title", "Samples before and after calibration");
    setText("clouds-cap", "Left: the raw samples m\u0303 about b with the fitted ellipsoid " +
      "(red wireframe). Right: the calibrated m = Cinv (m\u0303 \u2212 b) with the sphere of " +
      "radius F = " + fmt(data.F, 6) + unitText() + ". " + shown + ". Drag to turn both; " +
      "double-click to reset the view.");
  } else {
    // Raw samples only, about the middle of their range.
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let k = 0; k < data.raw.length; ++k) {
      lo[k % 3] = Math.min(lo[k % 3], data.raw[k]);
      hi[k % 3] = Math.max(hi[k % 3], data.raw[k]);
    }
    addCloud("raw3d", data.raw, [0, 1, 2].map(i => (lo[i] + hi[i]) / 2), null, [31, 119, 180],
      "raw m\u0303" + unitLabel());
    document.getElementById("cal3d").remove();
    setText("clouds-title", "Raw samples");
    setText("clouds-cap", "The raw samples m\u0303 about the middle of their range (no " +
      "calibration given). " + shown + ". Drag to turn; double-click to reset the view.");
  }
  let drag = null, pending = false;
  const redraw = () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; drawClouds(); });
  };
  for (const c of clouds) {
    const cv = c.canvas;
    cv.addEventListener("pointerdown", e => {
      drag = [e.clientX, e.clientY];
      cv.setPointerCapture(e.pointerId);
      cv.style.cursor = "grabbing";
    });
    cv.addEventListener("pointermove", e => {
      if (!drag) return;
      view.yaw += 0.01 * (e.clientX - drag[0]);
      view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + 0.01 * (e.clientY - drag[1])));
      drag = [e.clientX, e.clientY];
      redraw();
    });
    const end = () => { drag = null; cv.style.cursor = "grab"; };
    cv.addEventListener("pointerup", end);
    cv.addEventListener("pointercancel", end);
    cv.addEventListener("dblclick", () => { view.yaw = -0.8; view.pitch = 0.35; redraw(); });
  }
  window.addEventListener("resize", redraw);
  drawClouds();
}

// ---- drawing, then the self-check -------------------------------------------------------------
function step(name, f) {
  try { f(); } catch (e) { failures.push(name + ": " + e.message); }
}
if (data) {
  if (!data.calibrated) document.getElementById("p-residual").remove();
  step("coverage", drawCoverage);
  step("samples", setupClouds);
  if (data.calibrated) step("residual", drawResidual);
  step("magnitude", drawMagnitude);
}

// Non-white pixels of a canvas.
function ink(cv) {
  const d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i] < 245 || d[i + 1] < 245 || d[i + 2] < 245) ++n;
  return n;
}
function selfCheck() {
  const bins = data.coverage.bands * data.coverage.sectors;
  if (data.coverage.count.length !== bins) failures.push("data: coverage has the wrong size");
  if (data.raw.length === 0 || data.raw.length % 3 !== 0) failures.push("data: no raw samples");
  if (data.calibrated && (!data.cal || data.cal.length !== data.raw.length))
    failures.push("data: calibrated samples missing");
  const panels = [["summary", document.getElementById("summary")]];
  if (document.querySelectorAll("#summary tr").length < 3) failures.push("summary: no rows");
  for (const c of clouds) {
    if (ink(c.canvas) < 500) failures.push(c.canvas.id + ": nothing drawn");
    panels.push([c.canvas.id, c.canvas]);
  }
  if (clouds.length !== (data.calibrated ? 2 : 1)) failures.push("samples: wrong number of views");
  for (const id of data.calibrated ? ["coverage", "residual"] : ["coverage"]) {
    const svg = document.getElementById(id);
    if (svg.querySelectorAll("rect.bin").length !== bins) failures.push(id + ": bins missing");
    panels.push([id, svg]);
  }
  const line = document.getElementById("magnitude-line");
  if (!line || line.getAttribute("points").trim().split(" ").length < 2)
    failures.push("magnitude: no line");
  panels.push(["magnitude", document.getElementById("magnitude")]);
  // Where each panel's drawing is on the page, for a test that looks at a screenshot.
  document.body.dataset.panels = panels.map(p => {
    const r = p[1].getBoundingClientRect();
    return p[0] + ":" + [r.left + scrollX, r.top + scrollY, r.width, r.height].map(Math.round).join(",");
  }).join(";");
}
if (data) step("self-check", selfCheck);
const status = failures.length ? "fail: " + failures.join("; ") : "pass";
document.body.dataset.selfcheck = status;
const badge = document.getElementById("selfcheck");
badge.textContent = status;
badge.className = failures.length ? "fail" : "pass";
</script>
</body>
</html>
)html";

/// The template with each @@NAME@@ replaced by `values.at(NAME)`; the values are not scanned.
std::string fill(const std::string& tmpl, const std::map<std::string, std::string>& values) {
  std::string out;
  std::size_t pos = 0;
  while (true) {
    const std::size_t a = tmpl.find("@@", pos);
    if (a == std::string::npos) break;
    const std::size_t b = tmpl.find("@@", a + 2);
    out.append(tmpl, pos, a - pos);
    out += values.at(tmpl.substr(a + 2, b - a - 2));
    pos = b + 2;
  }
  return out + tmpl.substr(pos);
}

}  // namespace

std::string html_report(const HtmlReport& r) {
  std::string rows;
  for (const auto& row : r.summary)
    rows += "<tr><td class=\"k\">" + html_escape(row.label) + "</td><td class=\"v" +
            (row.level.empty() ? "" : " " + html_escape(row.level)) + "\">" +
            html_escape(row.value) + "</td></tr>\n";
  std::string sub = "Log <code>" + html_escape(r.log) + "</code>";
  sub += r.calibration.empty() ? std::string(", no calibration given")
                               : ", calibration <code>" + html_escape(r.calibration) + "</code>";
  if (!r.note.empty()) sub += ". " + html_escape(r.note);
  std::string plots;
  for (const auto& p : r.plots)
    plots += std::string(plots.empty() ? "Plots for print: " : ", ") + "<a href=\"" +
             html_escape(p) + "\">" + html_escape(p) + "</a>";
  if (!plots.empty()) plots += ".";
  return fill(page_template, {{"TITLE", html_escape(r.log)},
                              {"SUBTITLE", sub},
                              {"ROWS", rows},
                              {"PLOTS", plots},
                              {"DATA", data_json(r)}});
}

}  // namespace magarray::tool
