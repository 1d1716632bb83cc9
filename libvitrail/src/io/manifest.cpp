// SPDX-License-Identifier: Apache-2.0
// Capture manifests. TOML is read with toml++ and turned into JSON (nlohmann), so one
// interpreter serves both syntaxes and reports problems with the same entry paths.
#include "vitrail/io/manifest.h"

#include "vitrail/model/atomic_file.h"

#include <fnmatch.h>
#include <unistd.h>

#include <nlohmann/json.hpp>
#include <toml++/toml.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "vitrail/color/color.h"
#include "vitrail/io/image_io.h"
#include "vitrail/model/error.h"

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;

namespace vitrail {

const char* manifestSideName(ManifestSide side) {
  return side == ManifestSide::Observations ? "observations" : "illuminations";
}

ManifestSide manifestSideFromName(const std::string& name) {
  for (ManifestSide s : {ManifestSide::Observations, ManifestSide::Illuminations})
    if (name == manifestSideName(s)) return s;
  throw InvalidArgument("side must be 'observations' or 'illuminations', got '" + name + "'");
}

namespace {

constexpr const char* kFormat = "vitrail-capture";
constexpr int kVersion = 1;

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

std::string quotedList(const std::vector<std::string>& names) {
  std::string s;
  for (const auto& n : names) s += (s.empty() ? "'" : ", '") + n + "'";
  return s.empty() ? "(none)" : s;
}

/// Problems joined into one message, at most `limit` listed.
std::string joined(const std::vector<std::string>& problems, std::size_t limit = 20) {
  std::string s;
  for (std::size_t i = 0; i < problems.size() && i < limit; ++i) s += (i ? "\n" : "") + problems[i];
  if (problems.size() > limit) s += detail::concat("\n... and ", problems.size() - limit, " more problem(s)");
  return s;
}

std::string readText(const std::string& path) {
  std::error_code ec;
  const auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw IoError("cannot read manifest '" + path + "': no such file");
  if (fs::is_directory(st)) throw IoError("cannot read manifest '" + path + "': is a directory, expected a .toml or .json file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError("cannot read manifest '" + path + "': " + std::strerror(errno));
  std::ostringstream os;
  os << in.rdbuf();
  return os.str();
}

json tomlToJson(const toml::node& n) {
  if (const auto* t = n.as_table()) {
    json o = json::object();
    for (auto&& [k, v] : *t) o[std::string(k.str())] = tomlToJson(v);
    return o;
  }
  if (const auto* a = n.as_array()) {
    json arr = json::array();
    for (auto&& v : *a) arr.push_back(tomlToJson(v));
    return arr;
  }
  if (const auto* s = n.as_string()) return s->get();
  if (const auto* i = n.as_integer()) return i->get();
  if (const auto* f = n.as_floating_point()) return f->get();
  if (const auto* b = n.as_boolean()) return b->get();
  // Dates and times: kept as text.
  std::ostringstream os;
  n.visit([&](auto&& v) {
    if constexpr (toml::is_date<decltype(v)> || toml::is_time<decltype(v)> || toml::is_date_time<decltype(v)>) os << v;
  });
  return os.str();
}

void jsonToToml(const json& j, toml::table& out);

toml::array jsonArrayToToml(const json& j) {
  toml::array a;
  for (const auto& v : j) {
    if (v.is_object()) {
      toml::table t;
      jsonToToml(v, t);
      a.push_back(std::move(t));
    } else if (v.is_array()) {
      a.push_back(jsonArrayToToml(v));
    } else if (v.is_string()) {
      a.push_back(v.get<std::string>());
    } else if (v.is_boolean()) {
      a.push_back(v.get<bool>());
    } else if (v.is_number_integer()) {
      a.push_back(v.get<std::int64_t>());
    } else if (v.is_number()) {
      a.push_back(v.get<double>());
    }
  }
  return a;
}

void jsonToToml(const json& j, toml::table& out) {
  for (const auto& [k, v] : j.items()) {
    if (v.is_object()) {
      toml::table t;
      jsonToToml(v, t);
      out.insert(k, std::move(t));
    } else if (v.is_array()) {
      out.insert(k, jsonArrayToToml(v));
    } else if (v.is_string()) {
      out.insert(k, v.get<std::string>());
    } else if (v.is_boolean()) {
      out.insert(k, v.get<bool>());
    } else if (v.is_number_integer()) {
      out.insert(k, v.get<std::int64_t>());
    } else if (v.is_number()) {
      out.insert(k, v.get<double>());
    }
  }
}

bool looksLikeJson(const std::string& path, const std::string& text) {
  const std::string ext = lower(fs::path(path).extension().string());
  if (ext == ".json") return true;
  if (ext == ".toml") return false;
  for (char c : text)
    if (!std::isspace(static_cast<unsigned char>(c))) return c == '{';
  return false;
}

json parseDocument(const std::string& path, const std::string& text) {
  if (looksLikeJson(path, text)) {
    try {
      return json::parse(text);
    } catch (const json::parse_error& e) {
      throw FormatError("manifest '" + path + "' is not valid JSON: " + e.what());
    }
  }
  try {
    return tomlToJson(toml::parse(text, path));
  } catch (const toml::parse_error& e) {
    throw FormatError(detail::concat("manifest '", path, "' is not valid TOML: line ", e.source().begin.line,
                                     ", column ", e.source().begin.column, ": ", e.description()));
  }
}

/// Reads the JSON tree, collecting problems as "<where>: <what>".
std::vector<std::string> matching(const fs::path& folder, const std::string& pattern);

/// A 3x3 matrix written as 9 values (row-major) or 3 rows of 3, as the flat list of its values;
/// any other shape gives a list whose size is not 9.
json flatMatrix3(const json& h) {
  if (!h.is_array()) return json::array();
  if (h.size() != 3 || !h[0].is_array()) return h;
  json flat = json::array();
  for (const json& row : h)
    if (row.is_array() && row.size() == 3)
      for (const json& v : row) flat.push_back(v);
  return flat;
}

class Interpreter {
 public:
  Interpreter(std::string path, fs::path folder, const ColorConfig& config, std::vector<std::string>& problems)
      : path_(std::move(path)), folder_(std::move(folder)), config_(config), problems_(problems) {}

  void bad(const std::string& where, const std::string& what) { problems_.push_back(path_ + ": " + where + ": " + what); }

  void keys(const json& obj, const std::string& where, std::initializer_list<const char*> allowed) {
    for (const auto& [k, v] : obj.items()) {
      bool ok = false;
      for (const char* a : allowed) ok = ok || k == a;
      if (!ok) {
        std::vector<std::string> names(allowed.begin(), allowed.end());
        bad(where.empty() ? k : where + "." + k, "unknown key; expected one of " + quotedList(names));
      }
    }
  }

  std::optional<std::string> text(const json& obj, const char* key, const std::string& where) {
    if (!obj.contains(key)) return std::nullopt;
    const json& v = obj[key];
    if (!v.is_string()) {
      bad(at(where, key), std::string("expected a string, got ") + v.type_name());
      return std::nullopt;
    }
    return v.get<std::string>();
  }

  std::optional<double> number(const json& v, const std::string& where) {
    if (!v.is_number()) {
      bad(where, std::string("expected a number, got ") + v.type_name());
      return std::nullopt;
    }
    const double d = v.get<double>();
    if (!std::isfinite(d)) {
      bad(where, "expected a finite number");
      return std::nullopt;
    }
    return d;
  }

  std::optional<Size2> size(const json& obj, const char* key, const std::string& where) {
    if (!obj.contains(key)) return std::nullopt;
    const json& v = obj[key];
    if (!v.is_array() || v.size() != 2 || !v[0].is_number_integer() || !v[1].is_number_integer() ||
        v[0].get<std::int64_t>() <= 0 || v[1].get<std::int64_t>() <= 0 || v[0].get<std::int64_t>() > 1 << 30 ||
        v[1].get<std::int64_t>() > 1 << 30) {
      bad(at(where, key), "expected [width, height], two positive integers, got " + v.dump());
      return std::nullopt;
    }
    return Size2{int(v[0].get<std::int64_t>()), int(v[1].get<std::int64_t>())};
  }

  /// Every element of `list` as a number into out[0..size), each problem reported as where[i].
  bool numbers(const json& list, double* out, const std::string& where) {
    bool ok = true;
    for (std::size_t i = 0; i < list.size(); ++i) {
      auto d = number(list[i], detail::concat(where, "[", i, "]"));
      ok = ok && d.has_value();
      if (d) out[i] = *d;
    }
    return ok;
  }

  std::string colorSpace(const json& obj, const char* key, const std::string& where) {
    auto s = text(obj, key, where);
    if (!s || s->empty()) return "";
    if (!config_.hasColorSpace(*s)) {
      bad(at(where, key), "unknown colour space '" + *s + "' in OCIO config '" + config_.path() + "'; known: " +
                              quotedList(config_.colorSpaces()));
      return "";
    }
    return *s;
  }

  std::string file(const std::string& name) {
    fs::path p(name);
    if (p.is_relative()) p = folder_ / p;
    return p.lexically_normal().string();
  }

  /// One exposure given as `exposure` (seconds) or `ev` (stops) in `obj`.
  void exposureOf(const json& obj, const std::string& where, ManifestFile& f) {
    if (obj.contains("exposure") && obj.contains("ev")) bad(where, "give 'exposure' (seconds) or 'ev' (stops), not both");
    if (obj.contains("exposure")) {
      auto d = number(obj["exposure"], at(where, "exposure"));
      if (d && *d <= 0) bad(at(where, "exposure"), detail::concat("must be positive (seconds), got ", *d));
      else if (d) f.exposure = *d;
    } else if (obj.contains("ev")) {
      auto d = number(obj["ev"], at(where, "ev"));
      if (d) f.ev = *d;
    }
  }

  ManifestImage side(const json& v, const std::string& where) {
    ManifestImage img;
    if (v.is_string()) {
      if (v.get<std::string>().empty()) bad(where, "empty file name");
      img.files.push_back({file(v.get<std::string>()), std::nullopt, std::nullopt});
      return img;
    }
    if (!v.is_object()) {
      bad(where, std::string("expected a file name or a table {file = ...} / {bracket = [...]}, got ") + v.type_name());
      return img;
    }
    keys(v, where, {"file", "bracket", "exposure", "ev", "exposures", "colorspace", "note"});
    img.colorSpace = colorSpace(v, "colorspace", where);
    const bool hasFile = v.contains("file"), hasBracket = v.contains("bracket");
    if (hasFile == hasBracket) {
      bad(where, hasFile ? "give 'file' or 'bracket', not both" : "missing 'file' (one image) or 'bracket' (exposures)");
      return img;
    }
    if (hasFile) {
      auto f = text(v, "file", where);
      if (v.contains("exposures")) bad(at(where, "exposures"), "only for a 'bracket'; use 'exposure' for one file");
      if (!f) {
        if (!v["file"].is_string()) return img;
      }
      ManifestFile mf{file(f.value_or("")), std::nullopt, std::nullopt};
      if (f && f->empty()) bad(at(where, "file"), "empty file name");
      exposureOf(v, where, mf);
      img.files.push_back(mf);
      return img;
    }
    img.bracket = true;
    const json& b = v["bracket"];
    if (!b.is_array() || b.empty()) {
      bad(at(where, "bracket"), "expected a non-empty list of files or {file, exposure | ev} tables");
      return img;
    }
    // Compact form: bracket = ["a.jpg", ...] with exposures = [...] or ev = [...] beside it.
    const json* list = nullptr;
    const char* unit = nullptr;
    if (v.contains("exposures")) {
      list = &v["exposures"];
      unit = "exposures";
    }
    if (v.contains("ev")) {
      if (list) bad(where, "give 'exposures' (seconds) or 'ev' (stops) for the bracket, not both");
      list = &v["ev"];
      unit = "ev";
    }
    if (v.contains("exposure")) bad(at(where, "exposure"), "a bracket takes 'exposures' (a list) or per-file 'exposure'");
    if (list && (!list->is_array() || list->size() != b.size())) {
      bad(at(where, unit), detail::concat("the bracket has ", b.size(), " file(s) but '", unit, "' has ",
                                          list->is_array() ? std::to_string(list->size()) : std::string("no list of"),
                                          " value(s); give one per file"));
      list = nullptr;
    }
    for (std::size_t i = 0; i < b.size(); ++i) {
      const std::string w = detail::concat(where, ".bracket[", i, "]");
      ManifestFile mf;
      if (b[i].is_string()) {
        mf.path = file(b[i].get<std::string>());
      } else if (b[i].is_object()) {
        keys(b[i], w, {"file", "exposure", "ev", "note"});
        auto f = text(b[i], "file", w);
        if (!f) {
          if (!b[i].contains("file")) bad(w, "missing 'file'");
          continue;
        }
        mf.path = file(*f);
        exposureOf(b[i], w, mf);
      } else {
        bad(w, std::string("expected a file name or {file, exposure | ev}, got ") + b[i].type_name());
        continue;
      }
      if (list) {
        if (mf.exposure || mf.ev) bad(w, std::string("exposure given twice: here and in '") + unit + "'");
        auto d = number((*list)[i], detail::concat(where, ".", unit, "[", i, "]"));
        if (d && std::string(unit) == "exposures") {
          if (*d <= 0) bad(detail::concat(where, ".exposures[", i, "]"), detail::concat("must be positive (seconds), got ", *d));
          else mf.exposure = *d;
        } else if (d) {
          mf.ev = *d;
        }
      }
      img.files.push_back(mf);
    }
    return img;
  }

  CaptureManifest manifest(const json& root) {
    CaptureManifest m;
    if (!root.is_object()) {
      bad("(top level)", std::string("expected a table/object, got ") + root.type_name());
      return m;
    }
    keys(root, "", {"format", "version", "description", "working_space", "geometry", "calibration", "defaults", "hdr",
                   "pairs"});
    if (auto f = text(root, "format", "")) {
      if (*f == "vitrail-simulation")
        bad("format", "this is a 'vitrail simulate' manifest of .npy arrays, not a capture manifest of images");
      else if (*f != kFormat)
        bad("format", "expected '" + std::string(kFormat) + "', got '" + *f + "'");
    }
    if (root.contains("version") && !(root["version"].is_number_integer() && root["version"].get<int>() == kVersion))
      bad("version", detail::concat("this library reads version ", kVersion, ", got ", root["version"].dump()));
    const std::string sceneLinear = config_.role("scene_linear");
    m.workingSpace = sceneLinear.empty() ? "Linear Rec.709" : sceneLinear;
    if (root.contains("working_space")) {
      const std::string ws = colorSpace(root, "working_space", "");
      if (!ws.empty()) {
        if (config_.isData(ws)) bad("working_space", "'" + ws + "' is a data space; the working space must be a colour space");
        else m.workingSpace = config_.canonicalName(ws);
      }
    }
    if (root.contains("geometry")) {
      const json& g = root["geometry"];
      if (!g.is_object()) {
        bad("geometry", "expected a table");
      } else {
        keys(g, "geometry", {"camera_size", "light_size", "window", "affine", "homography", "map"});
        if (auto s = size(g, "camera_size", "geometry")) m.geometry.camera = *s;
        if (auto s = size(g, "light_size", "geometry")) m.geometry.light = *s;
        if (g.contains("window")) {
          const json& w = g["window"];
          if (!w.is_number_integer() || w.get<std::int64_t>() < 1 || w.get<std::int64_t>() % 2 == 0 || w.get<std::int64_t>() > 999)
            bad("geometry.window", "expected a positive odd integer, got " + w.dump());
          else
            m.geometry.window = int(w.get<std::int64_t>());
        }
        if (g.contains("affine")) {
          const json& a = g["affine"];
          Affine2 af;
          if (!a.is_array() || a.size() != 6)
            bad("geometry.affine", "expected [a, b, c, d, e, f] (u = a x + b y + c, v = d x + e y + f), got " + a.dump());
          else if (numbers(a, af.m.data(), "geometry.affine"))
            m.geometry.affine = af;
        }
        if (g.contains("homography")) {
          const json& h = g["homography"];
          const json flat = flatMatrix3(h);
          Homography2 hm;
          if (flat.size() != 9)
            bad("geometry.homography", "expected 9 numbers (row-major) or 3 rows of 3: u = (h0 x + h1 y + h2) / "
                                       "(h6 x + h7 y + h8), v = (h3 x + h4 y + h5) / (h6 x + h7 y + h8), got " + h.dump());
          else if (numbers(flat, hm.m.data(), "geometry.homography"))
            m.geometry.homography = hm;
        }
        if (auto f = text(g, "map", "geometry")) {
          if (f->empty()) bad("geometry.map", "empty file name");
          else m.geometry.map = file(*f);
        }
        if (int(m.geometry.affine.has_value()) + int(m.geometry.homography.has_value()) + int(!m.geometry.map.empty()) > 1)
          bad("geometry", "give at most one of 'affine', 'homography' and 'map'");
      }
    }
    if (root.contains("calibration")) {
      const json& c = root["calibration"];
      if (!c.is_object()) {
        bad("calibration", "expected a table {frames = [...], period, output}");
      } else {
        keys(c, "calibration", {"frames", "period", "output", "colorspace", "note"});
        const std::string space = colorSpace(c, "colorspace", "calibration");
        if (!c.contains("frames")) {
          bad("calibration", "missing 'frames': the calibration images, in vitrail.calibration_frame_names order, "
                             "or a glob pattern ('cal/cal_*.exr', natural order)");
        } else if (c["frames"].is_string()) {
          const std::string pattern = c["frames"].get<std::string>();
          std::vector<std::string> found;
          try {
            found = matching(folder_, pattern);
          } catch (const IoError& e) {
            bad("calibration.frames", e.what());
          }
          if (found.empty()) bad("calibration.frames", "no file in '" + folder_.string() + "' matches '" + pattern + "'");
          for (const auto& f : found) {
            ManifestImage img;
            img.files.push_back({(folder_ / f).lexically_normal().string(), std::nullopt, std::nullopt});
            img.colorSpace = space;
            m.calibration.frames.push_back(std::move(img));
          }
        } else if (c["frames"].is_array() && !c["frames"].empty()) {
          const json& list = c["frames"];
          for (std::size_t i = 0; i < list.size(); ++i) {
            ManifestImage img = side(list[i], detail::concat("calibration.frames[", i, "]"));
            if (img.colorSpace.empty()) img.colorSpace = space;
            m.calibration.frames.push_back(std::move(img));
          }
        } else {
          bad("calibration.frames", "expected a non-empty list of files or a glob pattern, got " + c["frames"].dump());
        }
        if (c.contains("period")) {
          const json& pv = c["period"];
          if (!pv.is_number_integer() || pv.get<std::int64_t>() < 2 || pv.get<std::int64_t>() % 2 != 0 ||
              pv.get<std::int64_t>() > (1 << 20))
            bad("calibration.period", "expected an even integer >= 2 (light pixels), got " + pv.dump());
          else
            m.calibration.period = int(pv.get<std::int64_t>());
        }
        const auto out = text(c, "output", "calibration");
        m.calibration.output = file(out && !out->empty() ? *out : std::string("calibration"));
      }
    }
    if (root.contains("defaults")) {
      const json& d = root["defaults"];
      if (!d.is_object()) {
        bad("defaults", "expected a table");
      } else {
        keys(d, "defaults", {"observation_colorspace", "illumination_colorspace"});
        m.observationColorSpace = colorSpace(d, "observation_colorspace", "defaults");
        m.illuminationColorSpace = colorSpace(d, "illumination_colorspace", "defaults");
      }
    }
    if (root.contains("hdr")) {
      const json& h = root["hdr"];
      if (!h.is_object()) {
        bad("hdr", "expected a table");
      } else {
        keys(h, "hdr", {"clip", "saturation", "knee", "shot_noise", "read_noise"});
        auto get = [&](const char* k, double& out) {
          if (h.contains(k))
            if (auto d = number(h[k], at("hdr", k))) out = *d;
        };
        get("clip", m.hdr.clip);
        get("saturation", m.hdr.saturation);
        get("knee", m.hdr.knee);
        get("shot_noise", m.hdr.shotNoise);
        get("read_noise", m.hdr.readNoise);
        try {
          validate(m.hdr);
        } catch (const InvalidArgument& e) {
          bad("hdr", e.what());
        }
      }
    }
    if (!root.contains("pairs") || !root["pairs"].is_array() || root["pairs"].empty()) {
      bad("pairs", "missing or empty: list the observation/illumination pairs ([[pairs]] in TOML)");
      return m;
    }
    const json& pairs = root["pairs"];
    for (std::size_t i = 0; i < pairs.size(); ++i) {
      const std::string w = detail::concat("pairs[", i, "]");
      const json& p = pairs[i];
      ManifestPair pair;
      pair.index = int(i);
      if (!p.is_object()) {
        bad(w, std::string("expected a table {observation, illumination}, got ") + p.type_name());
        continue;
      }
      keys(p, w, {"observation", "illumination", "skip", "note"});
      for (const char* k : {"observation", "illumination"})
        if (!p.contains(k)) bad(w, std::string("missing '") + k + "': each observation needs its illumination");
      if (p.contains("observation")) pair.observation = side(p["observation"], w + ".observation");
      if (p.contains("illumination")) pair.illumination = side(p["illumination"], w + ".illumination");
      if (p.contains("skip")) {
        const json& s = p["skip"];
        if (s.is_boolean()) pair.skip = s.get<bool>() ? "skipped" : "";
        else if (s.is_string()) pair.skip = s.get<std::string>();
        else bad(w + ".skip", std::string("expected a reason (string) or true, got ") + s.type_name());
      }
      m.pairs.push_back(std::move(pair));
    }
    if (problems_.empty() && m.usedPairs() == 0) bad("pairs", "every pair is skipped: nothing to recover from");
    return m;
  }

 private:
  static std::string at(const std::string& where, const char* key) { return where.empty() ? key : where + "." + key; }
  std::string path_;
  fs::path folder_;
  const ColorConfig& config_;
  std::vector<std::string>& problems_;
};

std::string sideName(ManifestSide s) { return s == ManifestSide::Observations ? "observation" : "illumination"; }

json sideJson(const ManifestImage& img, const fs::path& folder) {
  auto rel = [&](const std::string& p) { return fs::path(p).lexically_proximate(folder).generic_string(); };
  auto exposure = [](json& o, const ManifestFile& f) {
    if (f.exposure) o["exposure"] = *f.exposure;
    if (f.ev) o["ev"] = *f.ev;
  };
  if (!img.bracket && img.files.size() == 1 && !img.files[0].exposure && !img.files[0].ev && img.colorSpace.empty())
    return rel(img.files[0].path);
  json o = json::object();
  if (img.bracket) {
    json b = json::array();
    for (const auto& f : img.files) {
      json e = json::object();
      e["file"] = rel(f.path);
      exposure(e, f);
      b.push_back(e);
    }
    o["bracket"] = b;
  } else if (!img.files.empty()) {
    o["file"] = rel(img.files[0].path);
    exposure(o, img.files[0]);
  }
  if (!img.colorSpace.empty()) o["colorspace"] = img.colorSpace;
  return o;
}

void writeAtomically(const std::string& path, const std::string& text) {
  const fs::path target(path);
  const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  std::error_code ec;
  if (!fs::is_directory(parent, ec)) throw IoError("cannot write manifest '" + path + "': folder '" + parent.string() + "' does not exist");
  writeFileAtomically(path, text, "writeManifest");
}

/// Natural order: runs of digits compare as numbers (obs_2 < obs_10).
bool naturalLess(const std::string& a, const std::string& b) {
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      std::size_t i2 = i, j2 = j;
      while (i2 < a.size() && std::isdigit(static_cast<unsigned char>(a[i2]))) ++i2;
      while (j2 < b.size() && std::isdigit(static_cast<unsigned char>(b[j2]))) ++j2;
      std::string x = a.substr(i, i2 - i), y = b.substr(j, j2 - j);
      x.erase(0, std::min(x.find_first_not_of('0'), x.size()));
      y.erase(0, std::min(y.find_first_not_of('0'), y.size()));
      if (x.size() != y.size()) return x.size() < y.size();
      if (x != y) return x < y;
      i = i2;
      j = j2;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

std::vector<std::string> matching(const fs::path& folder, const std::string& pattern) {
  std::vector<std::string> rel;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(folder, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    const std::string r = it->path().lexically_relative(folder).generic_string();
    if (::fnmatch(pattern.c_str(), r.c_str(), FNM_PATHNAME) == 0) rel.push_back(r);
  }
  if (ec) throw IoError("cannot list folder '" + folder.string() + "': " + ec.message());
  std::sort(rel.begin(), rel.end(), naturalLess);
  return rel;
}

}  // namespace

BandGeometry ManifestGeometry::toBandGeometry() const {
  require(camera.width > 0 && camera.height > 0, "manifest geometry: camera_size is not set");
  require(light.width > 0 && light.height > 0, "manifest geometry: light_size is not set");
  require(pendingCalibration.empty(), "manifest geometry: the manifest names calibration frames but '",
          pendingCalibration, "' holds no calibration.json yet: run 'vitrail calibrate --manifest MANIFEST' first");
  if (affine) return BandGeometry(camera, light, window, *affine);
  if (homography) return BandGeometry(camera, light, window, *homography);
  if (map.empty()) return BandGeometry(camera, light, window);
  const Image img = readImage(map);
  if (img.channels() < 2)
    throw FormatError(detail::concat("manifest geometry: map '", map, "' has ", img.channels(),
                                     " channel(s); expected u, v (light position of each camera pixel centre)"));
  if (img.width() != camera.width || img.height() != camera.height)
    throw FormatError(detail::concat("manifest geometry: map '", map, "' is ", img.width(), "x", img.height(),
                                     ", the camera ", camera.width, "x", camera.height));
  auto dense = std::make_shared<DenseMap>();
  dense->size = camera;
  dense->uv.resize(std::size_t(camera.area()) * 2);
  for (int y = 0; y < camera.height; ++y)
    for (int x = 0; x < camera.width; ++x)
      for (int k = 0; k < 2; ++k) dense->uv[2 * (std::size_t(y) * camera.width + x) + k] = img.at(y, x, k);
  try {
    return BandGeometry(camera, light, window, std::shared_ptr<const DenseMap>(std::move(dense)));
  } catch (const InvalidArgument& e) {
    throw FormatError("manifest geometry: map '" + map + "': " + e.what());
  }
}

namespace {
/// The geometry a finished calibration left in `folder` (calibration.json, map.exr), into `g`;
/// false when there is none yet.
bool readCalibrationResult(const std::string& folder, ManifestGeometry& g, std::vector<std::string>& problems,
                           const std::string& manifestPath) {
  const fs::path json_path = fs::path(folder) / "calibration.json";
  std::error_code ec;
  if (!fs::is_regular_file(json_path, ec)) return false;
  json r;
  try {
    r = json::parse(readText(json_path.string()));
  } catch (const std::exception& e) {
    problems.push_back(manifestPath + ": calibration result '" + json_path.string() + "': " + e.what());
    return true;
  }
  const std::string model = r.value("model", std::string());
  if (model == "homography") {
    const json flat = flatMatrix3(r.value("homography", json()));
    Homography2 h;
    bool ok = flat.size() == 9;
    for (std::size_t i = 0; ok && i < 9; ++i) {
      ok = flat[i].is_number();
      if (ok) h.m[i] = flat[i].get<double>();
    }
    if (!ok) {
      problems.push_back(manifestPath + ": calibration result '" + json_path.string() + "': 'homography' is not "
                         "3x3 numbers");
      return true;
    }
    g.homography = h;
  } else {
    g.map = (fs::path(folder) / "map.exr").lexically_normal().string();
  }
  return true;
}
}  // namespace

int CaptureManifest::usedPairs() const {
  return int(std::count_if(pairs.begin(), pairs.end(), [](const ManifestPair& p) { return p.skip.empty(); }));
}

namespace detail {

std::vector<ResolvedFrame> resolveSide(const CaptureManifest& m, ManifestSide side, const ColorConfig& config,
                                       std::vector<std::string>& problems) {
  const bool obs = side == ManifestSide::Observations;
  const Size2 expected = obs ? m.geometry.camera : m.geometry.light;
  const char* plane = obs ? "the camera (geometry.camera_size)" : "the light plane (geometry.light_size)";
  const std::string prefix = m.path.empty() ? std::string("manifest") : m.path;
  auto bad = [&](const std::string& where, const std::string& what) { problems.push_back(prefix + ": " + where + ": " + what); };
  std::vector<ResolvedFrame> frames;
  std::string firstChannelsFile, firstUnitWhere, firstUnit;
  int channels = 0;
  for (const ManifestPair& p : m.pairs) {
    if (!p.skip.empty()) continue;
    const ManifestImage& img = obs ? p.observation : p.illumination;
    const std::string where = detail::concat("pairs[", p.index, "].", sideName(side));
    ResolvedFrame f;
    f.pair = p.index;
    f.bracket = img.bracket;
    if (img.files.empty()) {
      bad(where, "no file");
      continue;
    }
    f.colorSpace = !img.colorSpace.empty() ? img.colorSpace
                   : !(obs ? m.observationColorSpace : m.illuminationColorSpace).empty()
                       ? (obs ? m.observationColorSpace : m.illuminationColorSpace)
                       : config.colorSpaceFromFilepath(img.files[0].path);
    bool ok = true;
    std::string unit;  // "seconds", "ev" or "none": one per frame, and one per side
    for (std::size_t i = 0; i < img.files.size(); ++i) {
      const ManifestFile& mf = img.files[i];
      const std::string w = img.bracket ? detail::concat(where, ".bracket[", i, "]") : where;
      ImageInfo info;
      try {
        info = imageInfo(mf.path);
      } catch (const IoError& e) {
        bad(w, e.what());
        ok = false;
        continue;
      }
      if (expected.width > 0 && info.size != expected) {
        bad(w, detail::concat("'", mf.path, "' is ", info.size.width, "x", info.size.height, " (W x H) but ", plane,
                              " is ", expected.width, "x", expected.height));
        ok = false;
      }
      const int c = info.channels >= 3 ? 3 : 1;
      if (channels == 0) {
        channels = c;
        firstChannelsFile = mf.path;
      } else if (c != channels) {
        bad(w, detail::concat("'", mf.path, "' gives ", c, " channel(s) (", c == 3 ? "RGB" : "grey", ") but '",
                              firstChannelsFile, "' gives ", channels, "; every ", sideName(side),
                              " must have the same channels"));
        ok = false;
      }
      double e = 1;
      std::string u = "none";
      if (mf.exposure) {
        e = *mf.exposure;
        u = "seconds";
      } else if (mf.ev) {
        e = std::exp2(*mf.ev);
        u = "ev";
      } else if (img.bracket) {
        if (info.exposureTime > 0) {
          e = info.exposureTime;
          u = "seconds";
        } else {
          bad(w, "missing exposure data for '" + mf.path +
                     "': give 'exposure' (seconds) or 'ev' (stops) for every bracket file (the file has no EXIF "
                     "ExposureTime)");
          ok = false;
        }
      }
      if (unit.empty()) {
        unit = u;
      } else if (u != unit && ok) {
        bad(w, "the bracket mixes exposures in " + unit + " and in " + u + "; give all of them in one unit");
        ok = false;
      }
      f.files.push_back(mf.path);
      f.exposures.push_back(e);
    }
    if (!ok) continue;
    // Frames share one scale only if their exposures do: seconds and relative stops (EV) do not
    // mix within a side. An unstated exposure (factor 1) goes with either.
    if (unit != "none") {
      if (firstUnit.empty()) {
        firstUnit = unit;
        firstUnitWhere = where;
      } else if (unit != firstUnit) {
        auto say = [](const std::string& x) { return x == "ev" ? std::string("exposures in EV (stops)") : std::string("exposures in seconds"); };
        bad(where, "gives " + say(unit) + " but " + firstUnitWhere + " gives " + say(firstUnit) +
                       "; use one unit for every " + sideName(side) + " so that frames share one scale");
        continue;
      }
    }
    f.channels = channels;
    frames.push_back(std::move(f));
  }
  return frames;
}

}  // namespace detail

std::vector<std::string> checkManifest(const CaptureManifest& m, const ColorConfig& config) {
  std::vector<std::string> problems;
  const std::string prefix = m.path.empty() ? std::string("manifest") : m.path;
  // A pending calibration is not a problem of the manifest: 'vitrail calibrate' resolves it.
  if (m.geometry.pendingCalibration.empty()) {
    try {
      (void)m.geometry.toBandGeometry();
    } catch (const std::exception& e) {
      problems.push_back(prefix + ": geometry: " + e.what());
    }
  }
  for (std::size_t i = 0; i < m.calibration.frames.size(); ++i) {
    for (const ManifestFile& f : m.calibration.frames[i].files) {
      try {
        const Size2 size = imageInfo(f.path).size;
        if (m.geometry.camera.width > 0 && size != m.geometry.camera)
          problems.push_back(detail::concat(prefix, ": calibration.frames[", i, "]: '", f.path, "' is ", size.width, "x",
                                            size.height, ", the camera ", m.geometry.camera.width, "x",
                                            m.geometry.camera.height));
      } catch (const IoError& e) {
        problems.push_back(detail::concat(prefix, ": calibration.frames[", i, "]: ", e.what()));
      }
    }
  }
  if (m.usedPairs() == 0) problems.push_back(prefix + ": pairs: no pair left once the skipped ones are removed");
  for (ManifestSide s : {ManifestSide::Observations, ManifestSide::Illuminations}) {
    (void)detail::resolveSide(m, s, config, problems);
    for (const ManifestPair& p : m.pairs) {
      const ManifestImage& img = s == ManifestSide::Observations ? p.observation : p.illumination;
      const std::string& cs = img.colorSpace;
      if (!cs.empty() && !config.hasColorSpace(cs))
        problems.push_back(detail::concat(prefix, ": pairs[", p.index, "].", sideName(s), ": unknown colour space '", cs,
                                          "'; known: ", quotedList(config.colorSpaces())));
    }
  }
  if (!config.hasColorSpace(m.workingSpace))
    problems.push_back(prefix + ": working_space: unknown colour space '" + m.workingSpace + "'; known: " +
                       quotedList(config.colorSpaces()));
  return problems;
}

CaptureManifest loadManifest(const std::string& path, const ColorConfig& config, bool checkFiles) {
  const std::string text = readText(path);
  const json root = parseDocument(path, text);
  std::vector<std::string> problems;
  const fs::path folder = fs::absolute(fs::path(path)).parent_path().lexically_normal();
  Interpreter in(path, folder, config, problems);
  CaptureManifest m = in.manifest(root);
  m.path = path;
  m.folder = folder.string();
  if (!problems.empty()) throw FormatError("invalid capture manifest:\n" + joined(problems));
  // Sizes left out come from the first used pair's files.
  for (const ManifestPair& p : m.pairs) {
    if (!p.skip.empty()) continue;
    for (ManifestSide s : {ManifestSide::Observations, ManifestSide::Illuminations}) {
      Size2& size = s == ManifestSide::Observations ? m.geometry.camera : m.geometry.light;
      const ManifestImage& img = s == ManifestSide::Observations ? p.observation : p.illumination;
      if (size.width > 0 || img.files.empty()) continue;
      try {
        size = imageInfo(img.files[0].path).size;
      } catch (const IoError& e) {
        problems.push_back(detail::concat(path, ": pairs[", p.index, "].", sideName(s), ": ", e.what(),
                                          " (needed for the size, since geometry.",
                                          s == ManifestSide::Observations ? "camera_size" : "light_size",
                                          " is not given)"));
      }
    }
    break;
  }
  // Calibration frames and no explicit map: the geometry is the calibration's result.
  ManifestGeometry& g = m.geometry;
  if (!m.calibration.empty() && !g.affine && !g.homography && g.map.empty() &&
      !readCalibrationResult(m.calibration.output, g, problems, path))
    g.pendingCalibration = m.calibration.output;
  if (!problems.empty()) throw FormatError("invalid capture manifest:\n" + joined(problems));
  if (checkFiles) {
    problems = checkManifest(m, config);
    if (!problems.empty()) throw FormatError("invalid capture manifest:\n" + joined(problems));
  }
  return m;
}

namespace {
/// Whether every float in `j` survives printing with 6 significant digits (toml++'s relaxed
/// precision, which prints like an ostream's default).
bool shortFloatsExact(const json& j) {
  if (j.is_number_float()) {
    const double v = j.get<double>();
    std::ostringstream os;
    os << v;
    return std::strtod(os.str().c_str(), nullptr) == v;
  }
  if (j.is_structured())
    for (const auto& x : j)
      if (!shortFloatsExact(x)) return false;
  return true;
}
}  // namespace

void saveManifest(const CaptureManifest& m, const std::string& path) {
  const std::string ext = lower(fs::path(path).extension().string());
  require(ext == ".toml" || ext == ".json", "saveManifest('", path, "'): the file must end in .toml or .json");
  const fs::path folder = fs::absolute(fs::path(path)).parent_path().lexically_normal();
  json root = json::object();
  root["format"] = kFormat;
  root["version"] = kVersion;
  root["working_space"] = m.workingSpace;
  json g = json::object();
  if (m.geometry.camera.width > 0) g["camera_size"] = {m.geometry.camera.width, m.geometry.camera.height};
  if (m.geometry.light.width > 0) g["light_size"] = {m.geometry.light.width, m.geometry.light.height};
  g["window"] = m.geometry.window;
  if (m.geometry.affine) g["affine"] = std::vector<double>(m.geometry.affine->m.begin(), m.geometry.affine->m.end());
  if (m.geometry.homography)
    g["homography"] = std::vector<double>(m.geometry.homography->m.begin(), m.geometry.homography->m.end());
  if (!m.geometry.map.empty()) g["map"] = fs::path(m.geometry.map).lexically_proximate(folder).generic_string();
  root["geometry"] = g;
  if (!m.calibration.empty()) {
    json c = json::object();
    json frames = json::array();
    for (const ManifestImage& img : m.calibration.frames) frames.push_back(sideJson(img, folder));
    c["frames"] = frames;
    if (m.calibration.period > 0) c["period"] = m.calibration.period;
    c["output"] = fs::path(m.calibration.output).lexically_proximate(folder).generic_string();
    root["calibration"] = c;
  }
  if (!m.observationColorSpace.empty() || !m.illuminationColorSpace.empty()) {
    json d = json::object();
    if (!m.observationColorSpace.empty()) d["observation_colorspace"] = m.observationColorSpace;
    if (!m.illuminationColorSpace.empty()) d["illumination_colorspace"] = m.illuminationColorSpace;
    root["defaults"] = d;
  }
  root["hdr"] = {{"clip", m.hdr.clip}, {"saturation", m.hdr.saturation}, {"knee", m.hdr.knee},
                 {"shot_noise", m.hdr.shotNoise}, {"read_noise", m.hdr.readNoise}};
  json pairs = json::array();
  for (const ManifestPair& p : m.pairs) {
    json e = json::object();
    e["observation"] = sideJson(p.observation, folder);
    e["illumination"] = sideJson(p.illumination, folder);
    if (!p.skip.empty()) e["skip"] = p.skip;
    pairs.push_back(e);
  }
  root["pairs"] = pairs;
  std::string text;
  if (ext == ".json") {
    text = root.dump(2) + "\n";
  } else {
    toml::table t;
    jsonToToml(root, t);
    // Entries of a pair print inline (`observation = { bracket = [...] }`), pairs as [[pairs]].
    if (auto* arr = t["pairs"].as_array())
      for (auto& node : *arr)
        if (auto* pt = node.as_table())
          for (auto&& [k, v] : *pt) {
            if (auto* st = v.as_table()) st->is_inline(true);
            if (auto* sa = v.as_array())
              for (auto& x : *sa)
                if (auto* xt = x.as_table()) xt->is_inline(true);
          }
    std::ostringstream os;
    os << "# VITRAIL capture manifest (docs/capture_manifest.md); paths relative to this file's folder.\n";
    // "double-quoted" strings; floats short (0.85, not 0.84999999999999998) when 6 significant
    // digits give every float of the file back exactly, else all at 17 (a fitted homography).
    auto flags = toml::toml_formatter::default_flags & ~toml::format_flags::allow_literal_strings;
    if (shortFloatsExact(root)) flags = flags | toml::format_flags::relaxed_float_precision;
    os << toml::toml_formatter(t, flags) << "\n";
    text = os.str();
  }
  writeAtomically(path, text);
}

CaptureManifest manifestForFolder(const std::string& folderName, const ManifestFolderOptions& o,
                                  const ColorConfig& config) {
  std::error_code ec;
  if (!fs::is_directory(folderName, ec)) throw IoError("cannot read folder '" + folderName + "': not a folder");
  const fs::path folder = fs::absolute(fs::path(folderName)).lexically_normal();
  require(o.window >= 1 && o.window % 2 == 1, "manifest for '", folderName, "': window must be a positive odd number, got ",
          o.window);
  require(o.bracket >= 0, "manifest for '", folderName, "': bracket must be >= 0, got ", o.bracket);
  const auto obs = matching(folder, o.observations);
  const auto ill = matching(folder, o.illuminations);
  auto none = [&](const std::string& what, const std::string& pattern) {
    std::vector<std::string> some = matching(folder, "*");
    if (some.size() > 8) some.resize(8);
    throw InvalidArgument("folder '" + folderName + "': no file matches the " + what + " pattern '" + pattern +
                          "'; files there: " + quotedList(some));
  };
  if (obs.empty()) none("observations", o.observations);
  if (ill.empty()) none("illuminations", o.illuminations);
  const std::size_t perFrame = o.bracket > 1 ? std::size_t(o.bracket) : 1;
  if (obs.size() != perFrame * ill.size())
    throw InvalidArgument(detail::concat("folder '", folderName, "': ", obs.size(), " file(s) match the observations pattern '",
                                         o.observations, "' but ", ill.size(), " match the illuminations pattern '",
                                         o.illuminations, "'", perFrame > 1 ? detail::concat("; with brackets of ", perFrame,
                                         " exposures, expected ", perFrame * ill.size(), " observation files") : std::string(),
                                         "; each observation needs its illumination"));
  if (perFrame > 1 && !o.bracketEv.empty())
    require(o.bracketEv.size() == perFrame, "manifest for '", folderName, "': brackets of ", perFrame, " exposures but ",
            o.bracketEv.size(), " EV value(s)");
  CaptureManifest m;
  m.folder = folder.string();
  const std::string sceneLinear = config.role("scene_linear");
  m.workingSpace = !o.workingSpace.empty() ? config.canonicalName(o.workingSpace)
                                           : (sceneLinear.empty() ? std::string("Linear Rec.709") : sceneLinear);
  for (const std::string* cs : {&o.observationColorSpace, &o.illuminationColorSpace})
    if (!cs->empty()) (void)config.canonicalName(*cs);  // throws naming it and the known ones
  m.observationColorSpace = o.observationColorSpace;
  m.illuminationColorSpace = o.illuminationColorSpace;
  m.geometry.window = o.window;
  m.geometry.camera = imageInfo((folder / obs[0]).string()).size;
  m.geometry.light = imageInfo((folder / ill[0]).string()).size;
  for (std::size_t i = 0; i < ill.size(); ++i) {
    ManifestPair p;
    p.index = int(i);
    p.illumination.files.push_back({(folder / ill[i]).string(), std::nullopt, std::nullopt});
    p.observation.bracket = perFrame > 1;
    for (std::size_t k = 0; k < perFrame; ++k) {
      ManifestFile f{(folder / obs[i * perFrame + k]).string(), std::nullopt, std::nullopt};
      if (perFrame > 1 && !o.bracketEv.empty()) f.ev = o.bracketEv[k];
      p.observation.files.push_back(f);
    }
    m.pairs.push_back(std::move(p));
  }
  return m;
}

}  // namespace vitrail
