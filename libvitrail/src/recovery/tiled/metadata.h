// SPDX-License-Identifier: Apache-2.0
// The metadata of a tiled recovery's file: the tiles' solver outcomes combined as a whole-image
// run reports them (recovery/tiled.h, "Metadata"). Private to libvitrail.
#pragma once

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <map>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "vitrail/model/ltm.h"

namespace vitrail::tiled_detail {

/// Integer metadata that every tile reports alike (sizes, options, flags); all other integers
/// are counts, summed over the tiles.
bool isSameForEveryTile(const std::string& key);

/// Warnings are lines. Lines from several tiles that differ only in their numbers merge into
/// one: counts — a number opening the line or either side of " of " ("150 of 300 window(s)") —
/// are summed over the tiles, any other number takes its largest value ("largest 1e+30").
struct WarningSet {
  struct Line {
    std::vector<std::string> text;    // text between numbers (numbers + 1 pieces)
    std::vector<std::string> number;  // as written
    std::vector<char> summed;
    std::vector<double> value;
  };
  std::vector<Line> lines;
  static Line parse(const std::string& s) {
    Line l;
    std::string piece;
    std::size_t i = 0;
    while (i < s.size()) {
      const bool digitStart = std::isdigit(static_cast<unsigned char>(s[i])) &&
                              (i == 0 || !std::isalnum(static_cast<unsigned char>(s[i - 1])));
      if (!digitStart) {
        piece += s[i++];
        continue;
      }
      std::size_t j = i;
      while (j < s.size() && (std::isdigit(static_cast<unsigned char>(s[j])) || s[j] == '.' ||
                              ((s[j] == 'e' || s[j] == 'E') && j + 1 < s.size() &&
                               (std::isdigit(static_cast<unsigned char>(s[j + 1])) || s[j + 1] == '+' || s[j + 1] == '-')) ||
                              ((s[j] == '+' || s[j] == '-') && (s[j - 1] == 'e' || s[j - 1] == 'E'))))
        ++j;
      while (j > i && s[j - 1] == '.') --j;  // a sentence's full stop is not part of the number
      l.text.push_back(piece);
      piece.clear();
      l.number.push_back(s.substr(i, j - i));
      l.value.push_back(std::strtod(l.number.back().c_str(), nullptr));
      i = j;
    }
    l.text.push_back(piece);
    for (std::size_t k = 0; k < l.number.size(); ++k) {
      const bool integer = l.number[k].find_first_of(".eE") == std::string::npos;
      const std::string& before = l.text[k];
      const std::string& after = l.text[k + 1];
      const bool count = (k == 0 && before.empty()) ||
                         (before.size() >= 4 && before.compare(before.size() - 4, 4, " of ") == 0) ||
                         after.rfind(" of ", 0) == 0;
      l.summed.push_back(char(integer && count));
    }
    return l;
  }
  void add(const std::string& text) {
    std::istringstream in(text);
    std::string s;
    while (std::getline(in, s)) {
      Line l = parse(s);
      auto same = std::find_if(lines.begin(), lines.end(), [&](const Line& o) { return o.text == l.text; });
      if (same == lines.end()) {
        lines.push_back(std::move(l));
        continue;
      }
      for (std::size_t k = 0; k < l.number.size(); ++k) {
        if (same->summed[k]) {
          same->value[k] += l.value[k];
          same->number[k] = std::to_string(std::int64_t(same->value[k]));
        } else if (l.value[k] > same->value[k]) {
          same->value[k] = l.value[k];
          same->number[k] = l.number[k];
        }
      }
    }
  }
  std::string text() const {
    std::string out;
    for (const Line& l : lines) {
      if (!out.empty()) out += "\n";
      for (std::size_t k = 0; k < l.text.size(); ++k) {
        out += l.text[k];
        if (k < l.number.size()) out += l.number[k];
      }
    }
    return out;
  }
};

/// Tile metadata combined: integer counts summed, `max_*` maximised, `min_*` minimised, means weighted by the tiles'
/// pixels, other values (method, options, sizes) as the tiles report them (the largest for
/// integers). Tiles whose light crop is dark in every frame are not solved (their rows are
/// zero, as a whole-image run finds) and add no counts.
struct MetadataMerger {
  Metadata md;
  WarningSet warnings;
  std::map<std::string, std::pair<double, double>> means;  // key → (weighted sum, weight)
  void add(const Metadata& tile, double weight = 1) {
    for (const auto& [k, v] : tile) {
      if (k == "warning") {
        if (const auto* s = std::get_if<std::string>(&v)) warnings.add(*s);
        continue;
      }
      if (const auto* d = std::get_if<double>(&v); d && k.find("mean") != std::string::npos) {
        auto& m = means[k];
        m.first += weight * *d;
        m.second += weight;
      }
      auto it = md.find(k);
      if (it == md.end()) {
        md[k] = v;
        continue;
      }
      if (const auto* i = std::get_if<std::int64_t>(&v)) {
        if (auto* o = std::get_if<std::int64_t>(&it->second)) *o = isSameForEveryTile(k) ? std::max(*o, *i) : *o + *i;
      } else if (const auto* d = std::get_if<double>(&v)) {
        if (auto* o = std::get_if<double>(&it->second)) {
          if (k.rfind("max_", 0) == 0) *o = std::max(*o, *d);
          else if (k.rfind("min_", 0) == 0) *o = std::min(*o, *d);
        }
      }
    }
  }
  Metadata result() const {
    Metadata out = md;
    for (const auto& [k, m] : means)
      if (m.second > 0) out[k] = m.first / m.second;
    const std::string w = warnings.text();
    if (!w.empty()) out["warning"] = w;
    return out;
  }
};


}  // namespace vitrail::tiled_detail
