// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/ltm.h"

#include <algorithm>
#include <cmath>

namespace vitrail {

Ltm Ltm::zeros(const BandGeometry& geometry, int channels, Coupling coupling) {
  require(channels >= 1, "Ltm: channels must be at least 1, got ", channels);
  Ltm t;
  t.geometry_ = geometry;
  t.channels_ = channels;
  t.coupling_ = coupling;
  t.band_.assign(std::size_t(geometry.cameraPixels()) * channels * t.rowLength(), 0.f);
  return t;
}

Ltm Ltm::fromBand(const BandGeometry& geometry, int channels, std::vector<float> band, Coupling coupling) {
  require(channels >= 1, "Ltm.from_band: channels must be at least 1, got ", channels);
  const int slots = coupling == Coupling::Coupled ? channels : 1;
  const std::size_t expected = std::size_t(geometry.cameraPixels()) * channels * slots * geometry.nu();
  require(band.size() == expected, "Ltm.from_band: band has ", band.size(), " weights, expected ", expected,
          " for ", geometry.describe(), " with ", channels, " channel(s)");
  Ltm t;
  t.geometry_ = geometry;
  t.channels_ = channels;
  t.coupling_ = coupling;
  t.band_ = std::move(band);
  const int w = geometry.window();
  const Size2 cam = geometry.camera();
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const Anchor a = geometry.anchor(x, y);
      for (int c = 0; c < channels; ++c) {
        const float* row = t.weights(x, y, c);
        for (int s = 0; s < slots; ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j) {
              const float v = row[(s * w + i) * w + j];
              require(std::isfinite(v), "Ltm.from_band: weight at pixel (x=", x, ", y=", y, "), channel ", c,
                      ", cell (", i, ", ", j, ") is not finite (", v, ")");
              require(v == 0.f || geometry.cellInside(a, i, j), "Ltm.from_band: pixel (x=", x, ", y=", y,
                      "), channel ", c, ", cell (", i, ", ", j, ") lies outside the light plane but holds ", v,
                      "; structural zeros must be 0");
            }
      }
    }
  return t;
}

std::int64_t Ltm::nonZeros() const {
  if (kind_ == LtmKind::Coded) return std::int64_t(terms_.size());
  std::int64_t n = 0;
  for (float v : band_) n += v != 0.f;
  return n;
}

void AtomSet::validate() const {
  require(count >= 1 && count <= 65536, "AtomSet: the atom count must be in [1, 65536], got ", count);
  require(window >= 1 && window % 2 == 1, "AtomSet: the atom window must be a positive odd number, got ", window);
  require(atoms.size() == std::size_t(count) * window * window, "AtomSet: ", atoms.size(), " values for ", count,
          " atoms of ", window, "x", window);
  for (int k = 0; k < count; ++k)
    for (int i = 0; i < window * window; ++i) {
      const float v = atom(k)[i];
      require(std::isfinite(v) && v >= 0.f, "AtomSet: atom ", k, " has a negative or non-finite value (", v,
              ") at cell ", i);
    }
}

Ltm Ltm::fromCodes(const BandGeometry& geometry, int channels, std::shared_ptr<const AtomSet> atoms,
                   std::vector<std::uint64_t> rowStart, std::vector<CodeTerm> terms, Coupling coupling) {
  require(channels >= 1, "Ltm.from_codes: channels must be at least 1, got ", channels);
  require(atoms != nullptr, "Ltm.from_codes: no atoms given");
  atoms->validate();
  require(atoms->window <= geometry.window(), "Ltm.from_codes: atoms are ", atoms->window, "x", atoms->window,
          " but the window is only ", geometry.window());
  Ltm t;
  t.geometry_ = geometry;
  t.channels_ = channels;
  t.coupling_ = coupling;
  t.kind_ = LtmKind::Coded;
  const std::size_t rows = std::size_t(geometry.cameraPixels()) * channels * t.slots();
  require(rowStart.size() == rows + 1, "Ltm.from_codes: row index has ", rowStart.size(), " entries, expected ",
          rows + 1);
  require(rowStart.front() == 0 && rowStart.back() == terms.size(),
          "Ltm.from_codes: row index must start at 0 and end at the term count (", terms.size(), ")");
  const int o = (geometry.window() - atoms->window) / 2;
  for (std::size_t r = 0; r < rows; ++r) {
    require(rowStart[r] <= rowStart[r + 1], "Ltm.from_codes: row index decreases at row ", r);
    for (std::uint64_t e = rowStart[r]; e < rowStart[r + 1]; ++e) {
      const CodeTerm& term = terms[e];
      require(term.atom < atoms->count, "Ltm.from_codes: row ", r, " term ", e - rowStart[r], " uses atom ",
              term.atom, " but the dictionary has ", atoms->count);
      require(std::abs(int(term.dx)) <= o && std::abs(int(term.dy)) <= o, "Ltm.from_codes: row ", r, " term ",
              e - rowStart[r], " shifts by (", int(term.dx), ", ", int(term.dy), ") but the window allows at most ", o);
      require(std::isfinite(term.weight) && term.weight >= 0.f, "Ltm.from_codes: row ", r, " term ",
              e - rowStart[r], " has weight ", term.weight, "; weights must be finite and non-negative");
    }
  }
  t.atoms_ = std::move(atoms);
  t.rowStart_ = std::move(rowStart);
  t.terms_ = std::move(terms);
  return t;
}

void Ltm::decodeRow(int x, int y, int c, int s, float* dst) const {
  const int nu = geometry_.nu(), w = geometry_.window();
  if (kind_ == LtmKind::Banded) {
    const float* src = weights(x, y, c) + std::size_t(s) * nu;
    std::copy(src, src + nu, dst);
    return;
  }
  std::fill(dst, dst + nu, 0.f);
  const Anchor a = geometry_.anchor(x, y);
  const int wd = atoms_->window, o = atomOffset();
  const std::size_t r = rowIndex(x, y, c, s);
  for (const CodeTerm* e = termsBegin(r); e != termsEnd(r); ++e) {
    const float* atom = atoms_->atom(e->atom);
    for (int i = 0; i < wd; ++i)
      for (int j = 0; j < wd; ++j) {
        const int wi = i + o + e->dy, wj = j + o + e->dx;
        if (geometry_.cellInside(a, wi, wj)) dst[wi * w + wj] += e->weight * atom[i * wd + j];
      }
  }
}

Ltm Ltm::decode() const {
  if (kind_ == LtmKind::Banded) return *this;
  Ltm out = zeros(geometry_, channels_, coupling_);
  out.metadata_ = metadata_;
  const int nu = geometry_.nu(), S = slots();
  for (int y = 0; y < geometry_.camera().height; ++y)
    for (int x = 0; x < geometry_.camera().width; ++x)
      for (int c = 0; c < channels_; ++c)
        for (int s = 0; s < S; ++s) decodeRow(x, y, c, s, out.weights(x, y, c) + s * nu);
  return out;
}

void clearStructuralZeros(Ltm& ltm) {
  const BandGeometry& g = ltm.geometry();
  const int w = g.window();
  for (int y = 0; y < g.camera().height; ++y)
    for (int x = 0; x < g.camera().width; ++x) {
      const Anchor a = g.anchor(x, y);
      for (int c = 0; c < ltm.channels(); ++c) {
        float* row = ltm.weights(x, y, c);
        for (int s = 0; s < ltm.slots(); ++s)
          for (int i = 0; i < w; ++i)
            for (int j = 0; j < w; ++j)
              if (!g.cellInside(a, i, j)) row[(s * w + i) * w + j] = 0.f;
      }
    }
}

}  // namespace vitrail
