// SPDX-License-Identifier: Apache-2.0
#include "vitrail/io/ltm_file.h"

#include <ImfChannelList.h>
#include <ImfDeepFrameBuffer.h>
#include <ImfDeepTiledInputPart.h>
#include <ImfDeepTiledOutputPart.h>
#include <ImfFrameBuffer.h>
#include <ImfIntAttribute.h>
#include <ImfMatrixAttribute.h>
#include <ImfPartType.h>
#include <ImfStandardAttributes.h>
#include <ImfStringAttribute.h>
#include <ImfThreading.h>
#include <ImfTileDescription.h>
#include <ImfTiledInputPart.h>
#include <ImfTiledOutputPart.h>
#include <Imath/half.h>

#include <algorithm>
#include <cmath>
#include <exception>
#include <functional>
#include <limits>
#include <memory>

#include "exr_support.h"
#include "vitrail/version.h"

namespace vitrail {

const char* exrCompressionName(ExrCompression c) {
  switch (c) {
    case ExrCompression::None: return "none";
    case ExrCompression::Rle: return "rle";
    case ExrCompression::Zips: return "zips";
    case ExrCompression::Zip: return "zip";
    case ExrCompression::Piz: return "piz";
  }
  return "?";
}

ExrCompression exrCompressionFromName(const std::string& name) {
  for (ExrCompression c : {ExrCompression::Zip, ExrCompression::Zips, ExrCompression::Piz, ExrCompression::Rle,
                           ExrCompression::None})
    if (name == exrCompressionName(c)) return c;
  throw InvalidArgument(detail::concat("compression must be one of 'zip', 'zips', 'piz', 'rle', 'none' (lossless only), got '",
                                       name, "'"));
}

using namespace io_detail;

namespace {

// ----------------------------------------------------------------------------------------
// Names

std::string channelName(int channels, int c) {
  if (channels == 1) return "Y";
  if (channels == 3) return std::string(1, "RGB"[c]);
  return "c" + std::to_string(c);
}

struct BandChannel {
  std::string name;
  int c, s;
};

std::vector<BandChannel> bandChannels(int channels, Coupling coupling) {
  std::vector<BandChannel> out;
  const int S = coupling == Coupling::Coupled ? channels : 1;
  for (int c = 0; c < channels; ++c)
    for (int s = 0; s < S; ++s)
      out.push_back({coupling == Coupling::Coupled ? channelName(channels, c) + "." + channelName(channels, s)
                                                   : channelName(channels, c),
                     c, s});
  return out;
}

/// Version 2: dictionaries of at most this many atoms store atom k as the HALF 1024 + k. Every
/// half in [1024, 2048) is an integer and they share one exponent, so the high byte is constant
/// and ZIP sees only the index bits (plain k as HALF spreads them over both bytes: 8% more
/// bytes for the codes). Version 1 stored k itself as HALF for K ≤ 2048.
constexpr int kHalfAtomOffset = 1024;
constexpr int kHalfAtomsV1 = 2048;

bool fitsHalf(float weight) { return float(Imath::half(weight)) == weight; }

const char* couplingName(Coupling c) { return c == Coupling::Coupled ? "coupled" : "per-channel"; }

int mosaicTileEdge(int requested, int window) {
  const int perTile = std::max(1, (requested + window - 1) / window);
  return std::min(perTile * window, 1024);
}

std::string metaText(const Metadata& md, const char* key, const std::string& option, const char* fallback) {
  if (!option.empty()) return option;
  const auto it = md.find(key);
  if (it != md.end())
    if (const auto* s = std::get_if<std::string>(&it->second)) return *s;
  return fallback;
}

// ----------------------------------------------------------------------------------------
// Writing

Imf::Header partHeader(const char* name, const std::string& type, int width, int height, int tile,
                       const LtmFileOptions& o) {
  Imf::Header h(width, height);
  h.setName(name);
  h.setType(type);
  h.setTileDescription(Imf::TileDescription(tile, tile, Imf::ONE_LEVEL));
  h.compression() = Imf::Compression(exrCompression(o.compression, type == Imf::DEEPTILE));
  return h;
}

// The part holding a dense camera-to-light map: channels u, v (float) over the camera grid.
constexpr const char* kMapPartName = "cameraToLight";

Imf::Header mapPartHeader(const BandGeometry& g, const LtmFileOptions& o) {
  Imf::Header h = partHeader(kMapPartName, Imf::TILEDIMAGE, g.camera().width, g.camera().height, 64, o);
  h.channels().insert("u", Imf::Channel(Imf::FLOAT));
  h.channels().insert("v", Imf::Channel(Imf::FLOAT));
  return h;
}

Imf::FrameBuffer mapFrameBuffer(const float* uv, int width) {
  Imf::FrameBuffer fb;
  char* base = reinterpret_cast<char*>(const_cast<float*>(uv));
  const std::size_t xs = 2 * sizeof(float), ys = xs * std::size_t(width);
  fb.insert("u", Imf::Slice(Imf::FLOAT, base, xs, ys));
  fb.insert("v", Imf::Slice(Imf::FLOAT, base + sizeof(float), xs, ys));
  return fb;
}

void writeMapPart(Imf::MultiPartOutputFile& out, int part, const DenseMap& map) {
  Imf::TiledOutputPart p(out, part);
  p.setFrameBuffer(mapFrameBuffer(map.uv.data(), map.size.width));
  p.writeTiles(0, p.numXTiles() - 1, 0, p.numYTiles() - 1);
}

void addGlobalAttributes(Imf::Header& h, const LtmStreamHeader& d, const LtmFileOptions& o, const char* op) {
  const BandGeometry& g = d.geometry;
  const bool coded = d.kind == LtmKind::Coded;
  h.insert("vitrail:formatVersion",
           Imf::IntAttribute(coded ? kLtmFormatVersion : kLtmBaseFormatVersion));
  h.insert("vitrail:libraryVersion", Imf::StringAttribute(version()));
  h.insert("vitrail:kind", Imf::StringAttribute(coded ? "coded" : "banded"));
  h.insert("vitrail:cameraWidth", Imf::IntAttribute(g.camera().width));
  h.insert("vitrail:cameraHeight", Imf::IntAttribute(g.camera().height));
  h.insert("vitrail:lightWidth", Imf::IntAttribute(g.light().width));
  h.insert("vitrail:lightHeight", Imf::IntAttribute(g.light().height));
  h.insert("vitrail:window", Imf::IntAttribute(g.window()));
  if (g.hasAffine() || g.mapKind() == MapKind::Homography) {
    // Imath's row-vector convention, so that V3d(x + 0.5, y + 0.5, 1) * M is the homogeneous
    // light position (the third column is (0, 0, 1) for an affine map).
    const auto m = g.homography().m;
    h.insert("vitrail:cameraToLight",
             Imf::M33dAttribute(Imath::M33d(m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8])));
  }
  if (g.mapKind() == MapKind::Dense)
    h.insert("vitrail:cameraToLight", Imf::StringAttribute(kMapPartName));
  // Crops of homography and dense geometries keep integer offsets into the map's frame.
  if (!(g.cameraOffset() == Offset2{})) {
    h.insert("vitrail:cameraOffsetX", Imf::IntAttribute(g.cameraOffset().x));
    h.insert("vitrail:cameraOffsetY", Imf::IntAttribute(g.cameraOffset().y));
  }
  if (!(g.lightOffset() == Offset2{})) {
    h.insert("vitrail:lightOffsetX", Imf::IntAttribute(g.lightOffset().x));
    h.insert("vitrail:lightOffsetY", Imf::IntAttribute(g.lightOffset().y));
  }
  h.insert("vitrail:coupling", Imf::StringAttribute(couplingName(d.coupling)));
  h.insert("vitrail:channels", Imf::IntAttribute(d.channels));
  h.insert("vitrail:colorSpace",
           Imf::StringAttribute(metaText(d.metadata, "color_space", o.colorSpace, "Linear Rec.709")));
  h.insert("vitrail:units", Imf::StringAttribute(metaText(d.metadata, "units", o.units, "relative transmittance")));
  if (coded) {
    h.insert("vitrail:atomCount", Imf::IntAttribute(d.atoms->count));
    h.insert("vitrail:atomWindow", Imf::IntAttribute(d.atoms->window));
    h.insert("vitrail:maxShift", Imf::IntAttribute((g.window() - d.atoms->window) / 2));
    setInt64(h, "vitrail:termCount", std::int64_t(d.terms));
  }
  std::string comment = detail::concat(
      "VITRAIL light transport matrix (", coded ? "coded" : "banded", "), camera ", g.camera().width, "x",
      g.camera().height, ", light ", g.light().width, "x", g.light().height, ", window ", g.window(), ". ",
      coded ? "Part 'codes': one deep sample per code term (atom, dx, dy, row = c*S+s, weight); part 'dictionary': "
              "the atoms."
            : "Part 'band': camera pixel (x, y)'s window cell (i, j) at mosaic pixel (x*w+j, y*w+i).",
      " See docs/ltm_file_format.md.");
  Imf::addComments(h, comment);
  writeMetadata(h, d.metadata, op);
}

// Camera rows [y0, y1) of the LTM being written, over the whole width: an LTM whose row
// (y - rowOffset) is camera row y. saveLtm hands out the whole LTM (offset 0); the streamed
// writer asks its source for one strip of file tiles at a time.
using StripAccess = std::function<const Ltm&(int y0, int y1, int& rowOffset)>;

void writeBand(Imf::MultiPartOutputFile& out, const LtmStreamHeader& d, const StripAccess& strips) {
  Imf::TiledOutputPart part(out, 0);
  const BandGeometry& g = d.geometry;
  const int w = g.window(), nu = g.nu(), W = g.camera().width;
  const int MW = W * w, MH = g.camera().height * w;
  const auto chans = bandChannels(d.channels, d.coupling);
  const int nch = int(chans.size()), S = d.coupling == Coupling::Coupled ? d.channels : 1;
  const int th = part.tileYSize();
  std::vector<float> buf(std::size_t(MW) * th * nch);
  Imf::FrameBuffer fb;
  // x absolute, y relative to the tile row: one buffer of a tile row serves every row.
  for (int k = 0; k < nch; ++k)
    fb.insert(chans[k].name, Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(buf.data() + k), sizeof(float) * nch,
                                        sizeof(float) * nch * std::size_t(MW), 1, 1, 0.0, false, true));
  part.setFrameBuffer(fb);
  for (int ty = 0; ty < part.numYTiles(); ++ty) {
    const int Y0 = ty * th, rows = std::min(th, MH - Y0);
    int offset = 0;
    const Ltm& strip = strips(Y0 / w, (Y0 + rows - 1) / w + 1, offset);
    for (int r = 0; r < rows; ++r) {
      const int Y = Y0 + r, y = Y / w, i = Y % w;
      float* line = buf.data() + std::size_t(r) * MW * nch;
      for (int x = 0; x < W; ++x) {
        const float* px = strip.weights(x, y - offset, 0);  // [c][s][i][j]
        for (int j = 0; j < w; ++j)
          for (int k = 0; k < nch; ++k)
            line[std::size_t(x * w + j) * nch + k] = px[std::size_t(chans[k].c * S + chans[k].s) * nu + i * w + j];
      }
    }
    part.writeTiles(0, part.numXTiles() - 1, ty, ty);
  }
}

void writeCodes(Imf::MultiPartOutputFile& out, const LtmStreamHeader& d, const StripAccess& strips) {
  Imf::DeepTiledOutputPart part(out, 0);
  const BandGeometry& g = d.geometry;
  const int S = d.coupling == Coupling::Coupled ? d.channels : 1;
  const int W = g.camera().width, H = g.camera().height, CS = d.channels * S;
  const int th = part.tileYSize();
  static const CodeTerm kNone{};
  const std::size_t px = std::size_t(W) * th;
  std::vector<unsigned> counts(px);
  std::vector<char*> pAtom(px), pDx(px), pDy(px), pRow(px), pWeight(px);
  std::vector<unsigned> atom, row;
  std::vector<Imath::half> atomHalf, dx, dy, weightHalf;
  const bool halfAtoms = d.atoms->count <= kHalfAtomOffset;
  Imf::DeepFrameBuffer fb;
  const std::size_t ps = sizeof(char*), ys = sizeof(char*) * std::size_t(W);
  fb.insertSampleCountSlice(Imf::Slice(Imf::UINT, reinterpret_cast<char*>(counts.data()), sizeof(unsigned),
                                       sizeof(unsigned) * std::size_t(W), 1, 1, 0.0, false, true));
  fb.insert("atom", Imf::DeepSlice(halfAtoms ? Imf::HALF : Imf::UINT, reinterpret_cast<char*>(pAtom.data()), ps, ys,
                                   halfAtoms ? sizeof(Imath::half) : sizeof(unsigned), 1, 1, 0.0, false, true));
  fb.insert("dx", Imf::DeepSlice(Imf::HALF, reinterpret_cast<char*>(pDx.data()), ps, ys, sizeof(Imath::half), 1, 1,
                                 0.0, false, true));
  fb.insert("dy", Imf::DeepSlice(Imf::HALF, reinterpret_cast<char*>(pDy.data()), ps, ys, sizeof(Imath::half), 1, 1,
                                 0.0, false, true));
  fb.insert("row", Imf::DeepSlice(Imf::UINT, reinterpret_cast<char*>(pRow.data()), ps, ys, sizeof(unsigned), 1, 1,
                                  0.0, false, true));
  // Float weights straight from the CodeTerms (stride sizeof(CodeTerm)): no copy, bit-exact.
  if (d.halfWeights)
    fb.insert("weight", Imf::DeepSlice(Imf::HALF, reinterpret_cast<char*>(pWeight.data()), ps, ys,
                                       sizeof(Imath::half), 1, 1, 0.0, false, true));
  else
    fb.insert("weight", Imf::DeepSlice(Imf::FLOAT, reinterpret_cast<char*>(pWeight.data()), ps, ys,
                                       sizeof(CodeTerm), 1, 1, 0.0, false, true));
  part.setFrameBuffer(fb);
  for (int ty = 0; ty < part.numYTiles(); ++ty) {
    const int y0 = ty * th, y1 = std::min(H, y0 + th);
    int offset = 0;
    const Ltm& strip = strips(y0, y1, offset);
    const auto& rs = strip.rowStarts();
    const CodeTerm* terms = strip.terms().data();
    if (!terms) terms = &kNone;
    const std::uint64_t e0 = rs[strip.rowIndex(0, y0 - offset, 0)];
    const std::uint64_t e1 = rs[strip.rowIndex(W - 1, y1 - 1 - offset, 0) + CS];
    const std::size_t n = std::size_t(e1 - e0) + 1;  // +1: valid pointers for empty pixels
    if (halfAtoms) atomHalf.assign(n, Imath::half(0.f));
    else atom.assign(n, 0);
    row.assign(n, 0);
    dx.assign(n, Imath::half(0.f));
    dy.assign(n, Imath::half(0.f));
    if (d.halfWeights) weightHalf.assign(n, Imath::half(0.f));
    for (int y = y0; y < y1; ++y)
      for (int x = 0; x < W; ++x) {
        const std::size_t r0 = strip.rowIndex(x, y - offset, 0), p = std::size_t(y - y0) * W + x;
        const std::uint64_t first = rs[r0] - e0;
        const std::uint64_t count = rs[r0 + CS] - rs[r0];
        require(count <= std::numeric_limits<int>::max(), "saveLtm: pixel (", x, ", ", y, ") has too many terms");
        counts[p] = unsigned(count);
        for (int k = 0; k < CS; ++k)
          for (std::uint64_t e = rs[r0 + k]; e < rs[r0 + k + 1]; ++e) {
            if (halfAtoms) atomHalf[e - e0] = Imath::half(float(kHalfAtomOffset + terms[e].atom));
            else atom[e - e0] = terms[e].atom;
            dx[e - e0] = Imath::half(float(terms[e].dx));
            dy[e - e0] = Imath::half(float(terms[e].dy));
            row[e - e0] = unsigned(k);
            if (d.halfWeights) weightHalf[e - e0] = Imath::half(terms[e].weight);  // exact: checked before
          }
        pAtom[p] = halfAtoms ? reinterpret_cast<char*>(atomHalf.data() + first) : reinterpret_cast<char*>(atom.data() + first);
        pDx[p] = reinterpret_cast<char*>(dx.data() + first);
        pDy[p] = reinterpret_cast<char*>(dy.data() + first);
        pRow[p] = reinterpret_cast<char*>(row.data() + first);
        pWeight[p] = d.halfWeights
                         ? reinterpret_cast<char*>(weightHalf.data() + first)
                         : const_cast<char*>(reinterpret_cast<const char*>(&(terms + (count ? rs[r0] : 0))->weight));
      }
    part.writeTiles(0, part.numXTiles() - 1, ty, ty);
  }
}

void checkSavable(const LtmStreamHeader& d, const LtmFileOptions& o, const char* op) {
  require(d.channels >= 1, op, ": the LTM is empty");
  require(o.mosaicTile >= 1 && o.mosaicTile <= 1024, op, ": mosaicTile must be in [1, 1024], got ", o.mosaicTile);
  require(o.codeTile >= 1 && o.codeTile <= 1024, op, ": codeTile must be in [1, 1024], got ", o.codeTile);
  const BandGeometry& g = d.geometry;
  require(std::int64_t(g.camera().width) * g.window() < kMaxDimension &&
              std::int64_t(g.camera().height) * g.window() < kMaxDimension,
          op, ": ", g.describe(), " is too large for one file (the band mosaic would exceed 2^30 pixels a side); "
          "save it as blocks");
  require(d.channels <= 64, op, ": at most 64 channels, got ", d.channels);
  if (d.kind == LtmKind::Coded) {
    require(d.atoms != nullptr && d.atoms->count >= 1, op, ": a coded LTM needs its atoms");
    require(g.window() >= d.atoms->window && (g.window() - d.atoms->window) % 2 == 0, op, ": window ", g.window(),
            " cannot hold ", d.atoms->window, "x", d.atoms->window, " atoms");
  }
}

// Builds the headers, writes the parts through `strips`, commits atomically.
void writeLtmFile(const LtmStreamHeader& d, const StripAccess& strips, const std::string& path,
                  const LtmFileOptions& o, const char* op, const std::function<void()>& beforeCommit) {
  checkSavable(d, o, op);
  const BandGeometry& g = d.geometry;
  const bool coded = d.kind == LtmKind::Coded;
  // Everything that can be refused is refused before the temporary file exists.
  std::vector<Imf::Header> headers;
  if (!coded) {
    const int w = g.window();
    Imf::Header h = partHeader("band", Imf::TILEDIMAGE, g.camera().width * w, g.camera().height * w,
                               mosaicTileEdge(o.mosaicTile, w), o);
    for (const auto& ch : bandChannels(d.channels, d.coupling)) h.channels().insert(ch.name, Imf::Channel(Imf::FLOAT));
    addGlobalAttributes(h, d, o, op);
    headers.push_back(std::move(h));
  } else {
    Imf::Header h = partHeader("codes", Imf::DEEPTILE, g.camera().width, g.camera().height, o.codeTile, o);
    h.channels().insert("atom", Imf::Channel(d.atoms->count <= kHalfAtomOffset ? Imf::HALF : Imf::UINT));
    h.channels().insert("dx", Imf::Channel(Imf::HALF));
    h.channels().insert("dy", Imf::Channel(Imf::HALF));
    h.channels().insert("row", Imf::Channel(Imf::UINT));
    h.channels().insert("weight", Imf::Channel(d.halfWeights ? Imf::HALF : Imf::FLOAT));
    addGlobalAttributes(h, d, o, op);
    const AtomSet& a = *d.atoms;
    Imf::Header dh = atomMosaicHeader(a.count, a.window, o);
    writeMetadata(dh, a.metadata, op);
    // Multi-part files share one display window.
    dh.displayWindow() = h.displayWindow();
    headers.push_back(std::move(h));
    headers.push_back(std::move(dh));
  }

  const bool dense = g.mapKind() == MapKind::Dense;
  if (dense) {
    Imf::Header mh = mapPartHeader(g, o);
    mh.displayWindow() = headers[0].displayWindow();
    headers.push_back(std::move(mh));
  }
  for (Imf::Header& h : headers) signHeader(h);

  ExrOutputFile file(path, op);
  std::exception_ptr sourceError;  // the strip source's own exception, passed on unchanged
  const StripAccess guarded = [&](int y0, int y1, int& offset) -> const Ltm& {
    try {
      return strips(y0, y1, offset);
    } catch (...) {
      sourceError = std::current_exception();
      throw;
    }
  };
  try {
    {
      Imf::MultiPartOutputFile out(file.stream(), headers.data(), int(headers.size()), false, Imf::globalThreadCount());
      if (coded) {
        writeCodes(out, d, guarded);
        writeAtomMosaic(out, 1, d.atoms->count, d.atoms->window, d.atoms->atoms.data());
      } else {
        writeBand(out, d, guarded);
      }
      if (dense) writeMapPart(out, int(headers.size()) - 1, *g.denseMap());
    }  // the destructor writes the offset tables (and swallows their errors: commit() checks)
    if (beforeCommit) {
      try {
        beforeCommit();
      } catch (...) {
        sourceError = std::current_exception();
        throw;
      }
    }
    file.commit();
  } catch (const IoError&) {
    throw;
  } catch (const std::exception& e) {
    if (sourceError) std::rethrow_exception(sourceError);
    file.checkWrites();
    throw Error(detail::concat(op, ": cannot write '", path, "': ", e.what()));
  }
}

}  // namespace

LtmStreamHeader streamHeaderOf(const Ltm& ltm) {
  LtmStreamHeader d;
  d.kind = ltm.kind();
  d.geometry = ltm.geometry();
  d.channels = ltm.channels();
  d.coupling = ltm.coupling();
  if (ltm.kind() == LtmKind::Coded) {
    d.atoms = ltm.atomSet();
    d.terms = ltm.terms().size();
    d.halfWeights = weightsFitHalf(ltm.terms());
  }
  d.metadata = ltm.metadata();
  return d;
}

bool weightsFitHalf(const std::vector<CodeTerm>& terms) {
  return std::all_of(terms.begin(), terms.end(),
                     [](const CodeTerm& t) { return fitsHalf(t.weight); });
}

void saveLtm(const Ltm& ltm, const std::string& path, const LtmFileOptions& o) {
  require(ltm.channels() >= 1, "saveLtm: the LTM is empty");
  const StripAccess whole = [&](int, int, int& offset) -> const Ltm& {
    offset = 0;
    return ltm;
  };
  LtmFileOptions options = o;
  // The LTM's own colour space, unless the caller or its metadata name one.
  if (options.colorSpace.empty() && !ltm.colorSpace().empty() && !ltm.metadata().count("color_space"))
    options.colorSpace = ltm.colorSpace();
  writeLtmFile(streamHeaderOf(ltm), whole, path, options, "saveLtm", nullptr);
}

void saveLtmStreamed(const LtmStreamHeader& d, const LtmStripSource& source, const std::string& path,
                     const LtmFileOptions& o) {
  const char* op = "saveLtmStreamed";
  require(bool(source), op, ": no strip source");
  const BandGeometry& g = d.geometry;
  const int W = g.camera().width;
  Ltm strip;
  std::uint64_t terms = 0;
  int nextRow = 0;
  // Each strip is checked against the header: a wrong strip must not become a valid-looking file.
  const StripAccess access = [&](int y0, int y1, int& offset) -> const Ltm& {
    strip = source(y0, y1);
    const BandGeometry& sg = strip.geometry();
    require(strip.kind() == d.kind && strip.channels() == d.channels && strip.coupling() == d.coupling, op,
            ": the strip of rows [", y0, ", ", y1, ") is not a ", d.kind == LtmKind::Coded ? "coded" : "banded", " ",
            d.channels, "-channel LTM of the header's coupling");
    require(sg.camera().width == W && sg.camera().height == y1 - y0 && sg.light() == g.light() &&
                sg.window() == g.window(),
            op, ": the strip of rows [", y0, ", ", y1, ") has ", sg.describe(), ", expected ", W, "x", y1 - y0,
            " camera pixels on the header's light plane and window");
    require(y0 == nextRow, op, ": strips must come in order (asked for row ", y0, " after ", nextRow, ")");
    for (int y = y0; y < y1; ++y)
      for (int x = 0; x < W; ++x)
        require(sg.anchor(x, y - y0) == g.anchor(x, y), op, ": the strip's window of camera pixel (", x, ", ", y,
                ") is not the header geometry's");
    if (d.kind == LtmKind::Coded) {
      const AtomSet& a = strip.atoms();
      require(&a == d.atoms.get() || (a.count == d.atoms->count && a.window == d.atoms->window && a.atoms == d.atoms->atoms),
              op, ": the strip of rows [", y0, ", ", y1, ") refers to other atoms than the header");
      terms += strip.terms().size();
      // A weight that is not a half float would be lost in a HALF channel.
      if (d.halfWeights && !weightsFitHalf(strip.terms()))
        for (int y = y0; y < y1; ++y)
          for (int x = 0; x < W; ++x) {
            const std::size_t r0 = strip.rowIndex(x, y - y0, 0);
            for (const CodeTerm* e = strip.termsBegin(r0); e != strip.termsEnd(r0 + strip.channels() * strip.slots() - 1); ++e)
              require(fitsHalf(e->weight), op, ": weight ", e->weight, " of camera pixel (", x, ", ", y,
                      ") is not a half float, but the header declared half weights");
          }
    }
    nextRow = y1;
    offset = y0;
    return strip;
  };
  const auto checkTotals = [&] {
    require(nextRow == g.camera().height, op, ": only rows [0, ", nextRow, ") were written");
    require(d.kind != LtmKind::Coded || terms == d.terms, op, ": the header announced ", d.terms,
            " code terms but the strips held ", terms);
  };
  writeLtmFile(d, access, path, o, op, checkTotals);
}

// ----------------------------------------------------------------------------------------
// Reading

namespace {

struct LtmHeader {
  int formatVersion = 0;
  std::string kind;
  std::optional<BandGeometry> geometry;
  int channels = 0;
  Coupling coupling = Coupling::PerChannel;
  int atomCount = 0, atomWindow = 0, maxShift = 0;
  std::int64_t termCount = 0;
  std::string colorSpace, units, libraryVersion;
  Metadata metadata;
  int dataPart = 0, dictPart = -1;
};

int findPart(const Imf::MultiPartInputFile& in, const char* name) {
  for (int p = 0; p < in.parts(); ++p)
    if (in.header(p).hasName() && in.header(p).name() == name) return p;
  return -1;
}

LtmHeader parseHeader(const Imf::MultiPartInputFile& in, FileReader& file, const char* op) {
  const std::string& path = file.path();
  const Imf::Header& h = in.header(0);
  HeaderReader hr(h, op, path, h.hasName() ? h.name() : std::string("0"));
  LtmHeader out;
  out.formatVersion = hr.integer("vitrail:formatVersion");  // in range: probeExr checked it
  out.kind = hr.text("vitrail:kind");
  out.libraryVersion = hr.textOr("vitrail:libraryVersion", "");
  out.metadata = readMetadata(h);
  if (out.kind == "dictionary") {
    if (in.parts() != 1 || findPart(in, "dictionary") != 0)
      hr.fail("a dictionary file has exactly one part, named \"dictionary\"");
    out.dictPart = 0;
    return out;
  }
  if (out.kind != "banded" && out.kind != "coded")
    hr.fail("vitrail:kind is '" + out.kind + "' (expected banded, coded or dictionary)");
  const int cw = hr.integer("vitrail:cameraWidth"), chh = hr.integer("vitrail:cameraHeight");
  const int lw = hr.integer("vitrail:lightWidth"), lh = hr.integer("vitrail:lightHeight");
  const int w = hr.integer("vitrail:window");
  // BandGeometry checks sizes; its InvalidArgument becomes a FormatError in guardedRead.
  int mapParts = 0;  // 1 when a dense map travels in its own part (the last)
  if (const auto* m = h.findTypedAttribute<Imf::M33dAttribute>("vitrail:cameraToLight")) {
    const Imath::M33d& M = m->value();
    if (M[0][2] == 0 && M[1][2] == 0 && M[2][2] == 1)
      out.geometry = BandGeometry({cw, chh}, {lw, lh}, w, Affine2{{M[0][0], M[1][0], M[2][0], M[0][1], M[1][1], M[2][1]}});
    else  // as stored (the sign fixed by the geometry saved, whose centre a crop's may not be)
      out.geometry = BandGeometry({cw, chh}, {lw, lh}, w,
                                  Homography2{{M[0][0], M[1][0], M[2][0], M[0][1], M[1][1], M[2][1], M[0][2], M[1][2], M[2][2]}},
                                  Offset2{}, Offset2{});
  } else if (const auto* name = h.findTypedAttribute<Imf::StringAttribute>("vitrail:cameraToLight")) {
    if (name->value() != kMapPartName)
      hr.fail("vitrail:cameraToLight names part '" + name->value() + "' (expected '" + kMapPartName + "')");
    const int mp = findPart(in, kMapPartName);
    if (mp < 1 || mp != in.parts() - 1) hr.fail(std::string("the dense map part '") + kMapPartName + "' is missing or not last");
    const Imf::Header& mh = in.header(mp);
    HeaderReader mr(mh, op, path, kMapPartName);
    const Imath::Box2i dw = mh.dataWindow();
    if (dw.min.x != 0 || dw.min.y != 0 || dw.max.x != cw - 1 || dw.max.y != chh - 1)
      mr.fail(detail::concat("data window is not the ", cw, "x", chh, " camera"));
    for (const char* c : {"u", "v"}) {
      const Imf::Channel* ch = mh.channels().findChannel(c);
      if (!ch || ch->type != Imf::FLOAT || ch->xSampling != 1 || ch->ySampling != 1)
        mr.fail(std::string("channel '") + c + "' is missing or not FLOAT");
    }
    if (mh.type() != Imf::TILEDIMAGE) mr.fail("is not a tiled image part");
    checkDeclaredSize(std::uint64_t(cw) * chh * 8, file, op, "the dense map");
    auto map = std::make_shared<DenseMap>();
    map->size = {cw, chh};
    map->uv.assign(std::size_t(cw) * chh * 2, 0.f);
    Imf::TiledInputPart part(const_cast<Imf::MultiPartInputFile&>(in), mp);
    part.setFrameBuffer(mapFrameBuffer(map->uv.data(), cw));
    part.readTiles(0, part.numXTiles() - 1, 0, part.numYTiles() - 1);
    out.geometry = BandGeometry({cw, chh}, {lw, lh}, w, std::shared_ptr<const DenseMap>(std::move(map)));
    mapParts = 1;
  } else {
    if (hr.has("vitrail:cameraToLight")) hr.fail("vitrail:cameraToLight is neither an m33d nor a part name");
    out.geometry = BandGeometry({cw, chh}, {lw, lh}, w);
  }
  const bool hasCameraOffset = hr.has("vitrail:cameraOffsetX") || hr.has("vitrail:cameraOffsetY");
  const bool hasLightOffset = hr.has("vitrail:lightOffsetX") || hr.has("vitrail:lightOffsetY");
  if (hasCameraOffset || hasLightOffset) {
    if (out.geometry->isAffine()) hr.fail("offsets are only stored with homography or dense maps");
    if (hasCameraOffset && out.geometry->mapKind() == MapKind::Dense)
      hr.fail("a dense map is stored sliced to the camera: it has no camera offset");
    const int ox = hasCameraOffset ? hr.integer("vitrail:cameraOffsetX") : 0;
    const int oy = hasCameraOffset ? hr.integer("vitrail:cameraOffsetY") : 0;
    const int lx = hasLightOffset ? hr.integer("vitrail:lightOffsetX") : 0;
    const int ly = hasLightOffset ? hr.integer("vitrail:lightOffsetY") : 0;
    out.geometry = out.geometry->withOffsets({ox, oy}, {lx, ly});
  }
  out.channels = hr.integer("vitrail:channels");
  if (out.channels < 1 || out.channels > 64) hr.fail(detail::concat("invalid vitrail:channels ", out.channels));
  const std::string coupling = hr.text("vitrail:coupling");
  if (coupling == "coupled") out.coupling = Coupling::Coupled;
  else if (coupling != "per-channel") hr.fail("vitrail:coupling is '" + coupling + "' (expected per-channel or coupled)");
  out.colorSpace = hr.text("vitrail:colorSpace");
  out.units = hr.text("vitrail:units");
  if (std::int64_t(cw) * w >= kMaxDimension || std::int64_t(chh) * w >= kMaxDimension)
    hr.fail("camera size times window exceeds the largest mosaic");

  const char* dataName = out.kind == "banded" ? "band" : "codes";
  if (findPart(in, dataName) != 0) hr.fail(detail::concat("the first part must be \"", dataName, "\""));
  const Imf::Header& d = in.header(0);
  const std::string wantType = out.kind == "banded" ? Imf::TILEDIMAGE : Imf::DEEPTILE;
  if (d.type() != wantType) hr.fail("part type is '" + d.type() + "', expected '" + wantType + "'");
  const Imath::Box2i dw = d.dataWindow();
  const int S = out.coupling == Coupling::Coupled ? out.channels : 1;
  const std::int64_t ww = out.kind == "banded" ? std::int64_t(cw) * w : cw;
  const std::int64_t wh = out.kind == "banded" ? std::int64_t(chh) * w : chh;
  if (dw.min.x != 0 || dw.min.y != 0 || dw.max.x + 1 != ww || dw.max.y + 1 != wh)
    hr.fail(detail::concat("data window ", dw.max.x + 1, "x", dw.max.y + 1, " does not match ", ww, "x", wh,
                           " for ", out.geometry->describe()));
  if (!losslessCompression(d.compression()))
    hr.fail("lossy compression '" + compressionName(d.compression()) + "' (VITRAIL files are lossless)");
  // The channel list must be exactly what the writer makes.
  std::vector<std::pair<std::string, Imf::PixelType>> want;
  if (out.kind == "banded") {
    for (const auto& c : bandChannels(out.channels, out.coupling)) want.emplace_back(c.name, Imf::FLOAT);
  } else {
    // atom: HALF or UINT (the HALF range is checked against K below); weight: version 2 may
    // store exact half weights as HALF.
    const Imf::Channel* a = d.channels().findChannel("atom");
    const Imf::Channel* wt = d.channels().findChannel("weight");
    want = {{"atom", a && a->type == Imf::HALF ? Imf::HALF : Imf::UINT},
            {"dx", Imf::HALF},
            {"dy", Imf::HALF},
            {"row", Imf::UINT},
            {"weight", out.formatVersion >= 2 && wt && wt->type == Imf::HALF ? Imf::HALF : Imf::FLOAT}};
  }
  int n = 0;
  for (auto it = d.channels().begin(); it != d.channels().end(); ++it) ++n;
  if (n != int(want.size())) hr.fail(detail::concat("has ", n, " channels, expected ", want.size()));
  for (const auto& [name, type] : want) {
    const Imf::Channel* c = d.channels().findChannel(name);
    if (!c) hr.fail("missing channel '" + name + "'");
    if (c->type != type || c->xSampling != 1 || c->ySampling != 1)
      hr.fail("channel '" + name + "' has the wrong type or sampling");
  }

  if (out.kind == "coded") {
    if (in.parts() != 2 + mapParts)
      hr.fail(detail::concat("a coded LTM file has ", 2 + mapParts, " parts, this one ", in.parts()));
    out.dictPart = findPart(in, "dictionary");
    if (out.dictPart != 1) hr.fail("the second part must be \"dictionary\"");
    out.atomCount = hr.integer("vitrail:atomCount");
    out.atomWindow = hr.integer("vitrail:atomWindow");
    out.maxShift = hr.integer("vitrail:maxShift");
    out.termCount = hr.int64("vitrail:termCount");
    if (out.atomWindow < 1 || out.atomWindow > w || out.atomWindow % 2 == 0 || out.maxShift != (w - out.atomWindow) / 2)
      hr.fail(detail::concat("atom window ", out.atomWindow, " and shift ", out.maxShift, " do not fit window ", w));
    if (out.atomCount < 1 || out.atomCount > 65536) hr.fail(detail::concat("invalid atom count ", out.atomCount));
    const int halfLimit = out.formatVersion >= 2 ? kHalfAtomOffset : kHalfAtomsV1;
    if (d.channels().findChannel("atom")->type == Imf::HALF && out.atomCount > halfLimit)
      hr.fail(detail::concat("HALF atom indices cannot address ", out.atomCount, " atoms (at most ", halfLimit,
                             " in version ", out.formatVersion, ")"));
    if (out.termCount < 0) hr.fail("negative vitrail:termCount");
    const Imf::Header& dh = in.header(1);
    HeaderReader dr(dh, op, path, "dictionary");
    if (dr.integer("vitrail:atomCount") != out.atomCount || dr.integer("vitrail:atomWindow") != out.atomWindow)
      dr.fail("atom count or window differ from the codes part");
    checkDeclaredSize(std::uint64_t(out.termCount) * 16, file, op, "vitrail:termCount");
  } else if (in.parts() != 1 + mapParts) {
    hr.fail(detail::concat("a banded LTM file has ", 1 + mapParts, " part(s), this one ", in.parts()));
  }
  if (out.kind == "banded")
    checkDeclaredSize(std::uint64_t(out.geometry->cameraPixels()) * out.channels * S * out.geometry->nu() * 4, file,
                      op, "the band");
  return out;
}


// Pointers for OpenEXR slices whose x is absolute: the buffer starts at column x0, and OpenEXR
// adds x * xStride back. Integer arithmetic, so that no out-of-range pointer is ever formed.
char* shiftedBase(void* p, int x0, std::size_t xStride) {
  return reinterpret_cast<char*>(reinterpret_cast<std::uintptr_t>(p) - std::uintptr_t(x0) * xStride);
}

struct Region {
  int x0, y0, width, height;
};

std::vector<float> readBand(Imf::MultiPartInputFile& in, const LtmHeader& hd, Region r) {
  const BandGeometry& g = *hd.geometry;
  const int w = g.window(), nu = g.nu(), C = hd.channels;
  const int S = hd.coupling == Coupling::Coupled ? C : 1, rowLen = S * nu;
  const auto chans = bandChannels(C, hd.coupling);
  const int nch = int(chans.size());
  Imf::TiledInputPart part(in, hd.dataPart);
  const int tw = int(part.tileXSize()), th = int(part.tileYSize()), MW = g.camera().width * w;
  const int X0 = r.x0 * w, X1 = (r.x0 + r.width) * w, Y0 = r.y0 * w, Y1 = (r.y0 + r.height) * w;
  const int tx0 = X0 / tw, tx1 = (X1 - 1) / tw, ty0 = Y0 / th, ty1 = (Y1 - 1) / th;
  const std::uint64_t tileBytes = std::uint64_t(tw) * th * nch * sizeof(float);
  const int perChunk = int(std::max<std::uint64_t>(1, kMaxBufferBytes / tileBytes));
  std::vector<float> band(std::size_t(r.width) * r.height * C * rowLen);
  std::vector<float> buf;
  const std::size_t xs = sizeof(float) * nch;
  for (int ty = ty0; ty <= ty1; ++ty) {
    const int tY0 = ty * th;
    for (int ca = tx0; ca <= tx1; ca += perChunk) {
      const int cb = std::min(tx1, ca + perChunk - 1);
      const int BX0 = ca * tw, BX1 = std::min(MW, (cb + 1) * tw), bw = BX1 - BX0;
      buf.assign(std::size_t(bw) * th * nch, 0.f);
      Imf::FrameBuffer fb;
      for (int k = 0; k < nch; ++k)
        fb.insert(chans[k].name, Imf::Slice(Imf::FLOAT, shiftedBase(buf.data() + k, BX0, xs), xs, xs * bw, 1, 1,
                                            0.0, false, true));
      part.setFrameBuffer(fb);
      part.readTiles(ca, cb, ty, ty);
      const int ya = std::max(Y0, tY0), yb = std::min(Y1, tY0 + th);
      const int xa = std::max(X0, BX0), xb = std::min(X1, BX1);
      for (int Y = ya; Y < yb; ++Y) {
        const int y = Y / w - r.y0, i = Y % w;
        const float* line = buf.data() + std::size_t(Y - tY0) * bw * nch;
        for (int X = xa; X < xb; ++X) {
          const int x = X / w - r.x0, j = X % w;
          float* px = band.data() + (std::size_t(y) * r.width + x) * C * rowLen;
          const float* src = line + std::size_t(X - BX0) * nch;
          for (int k = 0; k < nch; ++k) px[(chans[k].c * S + chans[k].s) * nu + i * w + j] = src[k];
        }
      }
    }
  }
  return band;
}

struct Codes {
  std::vector<std::uint64_t> rowStart;
  std::vector<CodeTerm> terms;
};

Codes readCodes(Imf::MultiPartInputFile& in, const LtmHeader& hd, Region r, FileReader& file, const char* op) {
  const BandGeometry& g = *hd.geometry;
  const int C = hd.channels, S = hd.coupling == Coupling::Coupled ? C : 1, CS = C * S;
  const int W = g.camera().width;
  Imf::DeepTiledInputPart part(in, hd.dataPart);
  const int tw = int(part.tileXSize()), th = int(part.tileYSize());
  const int tx0 = r.x0 / tw, tx1 = (r.x0 + r.width - 1) / tw, ty0 = r.y0 / th, ty1 = (r.y0 + r.height - 1) / th;
  const int perChunk = int(std::max<std::uint64_t>(1, (std::uint64_t(1) << 20) / (std::uint64_t(tw) * th)));
  auto fail = [&](int x, int y, const std::string& what) {
    formatError(op, file.path(), detail::concat("codes of camera pixel (", x, ", ", y, "): ", what));
  };

  Codes out;
  out.rowStart.reserve(std::size_t(r.width) * r.height * CS + 1);
  out.rowStart.push_back(0);
  std::uint64_t samplesSoFar = 0;
  std::vector<unsigned> counts, atom, row;
  std::vector<std::uint64_t> first;
  std::vector<Imath::half> atomHalf, dx, dy;
  const Imf::Channel* atomChannel = part.header().channels().findChannel("atom");
  const bool halfAtoms = atomChannel && atomChannel->type == Imf::HALF;
  const int atomOffset = hd.formatVersion >= 2 ? kHalfAtomOffset : 0;  // HALF atoms hold offset + k
  std::vector<float> weight;
  std::vector<char*> pAtom, pDx, pDy, pRow, pWeight;
  struct Chunk {
    int xa, xb;
    std::vector<CodeTerm> terms;
    std::vector<std::uint64_t> pixelStart;  // per crop pixel of the chunk, row-major, + end
    std::vector<std::uint32_t> rowCounts;   // per crop pixel, CS counts
  };
  for (int ty = ty0; ty <= ty1; ++ty) {
    const int tY0 = ty * th, ya = std::max(r.y0, tY0), yb = std::min(r.y0 + r.height, tY0 + th);
    std::vector<Chunk> chunks;
    for (int ca = tx0; ca <= tx1; ca += perChunk) {
      const int cb = std::min(tx1, ca + perChunk - 1);
      const int BX0 = ca * tw, BX1 = std::min(W, (cb + 1) * tw), bw = BX1 - BX0;
      const std::size_t px = std::size_t(bw) * th;
      counts.assign(px, 0);
      for (auto* v : {&pAtom, &pDx, &pDy, &pRow, &pWeight}) v->assign(px, nullptr);
      Imf::DeepFrameBuffer fb;
      const std::size_t ps = sizeof(char*);
      fb.insertSampleCountSlice(Imf::Slice(Imf::UINT, shiftedBase(counts.data(), BX0, sizeof(unsigned)),
                                           sizeof(unsigned), sizeof(unsigned) * bw, 1, 1, 0.0, false, true));
      auto deep = [&](const char* name, Imf::PixelType t, std::vector<char*>& p, std::size_t sampleSize) {
        fb.insert(name, Imf::DeepSlice(t, shiftedBase(p.data(), BX0, ps), ps, ps * bw, sampleSize, 1, 1, 0.0, false,
                                       true));
      };
      if (halfAtoms) deep("atom", Imf::HALF, pAtom, sizeof(Imath::half));
      else deep("atom", Imf::UINT, pAtom, sizeof(unsigned));
      deep("dx", Imf::HALF, pDx, sizeof(Imath::half));
      deep("dy", Imf::HALF, pDy, sizeof(Imath::half));
      deep("row", Imf::UINT, pRow, sizeof(unsigned));
      deep("weight", Imf::FLOAT, pWeight, sizeof(float));
      part.setFrameBuffer(fb);
      part.readPixelSampleCounts(ca, cb, ty, ty);
      first.assign(px + 1, 0);
      for (std::size_t p = 0; p < px; ++p) {
        if (counts[p] > (1u << 24)) fail(BX0 + int(p % bw), tY0 + int(p / bw), "implausible sample count");
        first[p + 1] = first[p] + counts[p];
      }
      const std::uint64_t total = first[px];
      samplesSoFar += total;
      checkDeclaredSize(samplesSoFar * 16, file, op, "the codes part's sample counts");
      const std::size_t n = std::size_t(total) + 1;
      if (halfAtoms) atomHalf.assign(n, Imath::half(0.f));
      else atom.assign(n, 0);
      row.assign(n, 0);
      dx.assign(n, Imath::half(0.f));
      dy.assign(n, Imath::half(0.f));
      weight.assign(n, 0.f);
      for (std::size_t p = 0; p < px; ++p) {
        pAtom[p] = halfAtoms ? reinterpret_cast<char*>(atomHalf.data() + first[p])
                             : reinterpret_cast<char*>(atom.data() + first[p]);
        pDx[p] = reinterpret_cast<char*>(dx.data() + first[p]);
        pDy[p] = reinterpret_cast<char*>(dy.data() + first[p]);
        pRow[p] = reinterpret_cast<char*>(row.data() + first[p]);
        pWeight[p] = reinterpret_cast<char*>(weight.data() + first[p]);
      }
      part.readTiles(ca, cb, ty, ty);

      Chunk ck;
      ck.xa = std::max(r.x0, BX0), ck.xb = std::min(r.x0 + r.width, BX1);
      std::vector<std::uint32_t> rc(CS);
      for (int y = ya; y < yb; ++y)
        for (int x = ck.xa; x < ck.xb; ++x) {
          const std::size_t p = std::size_t(y - tY0) * bw + (x - BX0);
          ck.pixelStart.push_back(ck.terms.size());
          std::fill(rc.begin(), rc.end(), 0);
          unsigned previous = 0;
          for (std::uint64_t e = first[p]; e < first[p + 1]; ++e) {
            const float fx = dx[e], fy = dy[e];
            unsigned k = 0;
            if (halfAtoms) {
              const float fa = float(atomHalf[e]) - float(atomOffset);
              if (!(fa >= 0.f && fa < float(kHalfAtomsV1)) || fa != std::floor(fa))
                fail(x, y, detail::concat("atom index ", fa, " (stored ", float(atomHalf[e]), " = ", atomOffset,
                                          " + index) is not a small non-negative integer"));
              k = unsigned(fa);
            } else {
              k = atom[e];
            }
            if (k > 65535) fail(x, y, detail::concat("atom index ", k, " out of range"));
            if (!(std::abs(fx) <= 127.f) || !(std::abs(fy) <= 127.f) || fx != std::floor(fx) || fy != std::floor(fy))
              fail(x, y, detail::concat("shift (", fx, ", ", fy, ") is not a small integer"));
            if (row[e] >= unsigned(CS) || row[e] < previous)
              fail(x, y, detail::concat("row ", row[e], " out of order or out of range (", CS, " rows a pixel)"));
            previous = row[e];
            ++rc[row[e]];
            ck.terms.push_back(CodeTerm{std::uint16_t(k), std::int8_t(fx), std::int8_t(fy), weight[e]});
          }
          ck.rowCounts.insert(ck.rowCounts.end(), rc.begin(), rc.end());
        }
      ck.pixelStart.push_back(ck.terms.size());
      chunks.push_back(std::move(ck));
    }
    // Chunks split a tile row by columns: interleave them back into row-major pixel order.
    for (int y = ya; y < yb; ++y)
      for (const Chunk& ck : chunks) {
        const int cwid = ck.xb - ck.xa;
        for (int x = ck.xa; x < ck.xb; ++x) {
          const std::size_t idx = std::size_t(y - ya) * cwid + (x - ck.xa);
          out.terms.insert(out.terms.end(), ck.terms.begin() + std::ptrdiff_t(ck.pixelStart[idx]),
                           ck.terms.begin() + std::ptrdiff_t(ck.pixelStart[idx + 1]));
          for (int k = 0; k < CS; ++k) out.rowStart.push_back(out.rowStart.back() + ck.rowCounts[idx * CS + k]);
        }
      }
  }
  return out;
}

/// Records the bytes read when a load or inspect ends, however it ends.
struct ReadRecorder {
  FileReader& file;
  ~ReadRecorder() { recordBytesRead(file.bytesRead()); }
};

Ltm loadImpl(const std::string& path, const char* op, const Region* region) {
  FileReader file(path, op);
  ReadRecorder recorder{file};
  probeExr(file, op);
  ExrIStream is(file);
  std::unique_ptr<Imf::MultiPartInputFile> in;
  const LtmHeader hd = guardedRead(op, file, [&] {
    in = std::make_unique<Imf::MultiPartInputFile>(is, Imf::globalThreadCount(), false);
    return parseHeader(*in, file, op);
  });
  if (hd.kind == "dictionary")
    formatError(op, path, "this is a dictionary file, not an LTM (read it with loadDictionaryExr)");
  const BandGeometry& g = *hd.geometry;
  Region r{0, 0, g.camera().width, g.camera().height};
  if (region) {
    r = *region;
    if (r.width < 1 || r.height < 1 || r.x0 < 0 || r.y0 < 0 || r.x0 > g.camera().width - r.width ||
        r.y0 > g.camera().height - r.height)
      throw OutOfRange(detail::concat(op, ": region (x0=", r.x0, ", y0=", r.y0, ", width=", r.width,
                                      ", height=", r.height, ") is empty or leaves the ", g.camera().width, "x",
                                      g.camera().height, " camera of '", path, "'"));
  }
  const BandGeometry cg = region ? cropGeometry(g, r.x0, r.y0, r.width, r.height) : g;
  return guardedRead(op, file, [&] {
    Ltm t;
    if (hd.kind == "banded") {
      t = Ltm::fromBand(cg, hd.channels, readBand(*in, hd, r), hd.coupling);
    } else {
      auto set = std::make_shared<AtomSet>();
      set->atoms = readAtomMosaic(*in, hd.dictPart, file, op, set->count, set->window);
      if (set->count != hd.atomCount || set->window != hd.atomWindow)
        formatError(op, path, "the dictionary part disagrees with the codes part on the atoms");
      set->metadata = readMetadata(in->header(hd.dictPart));
      Codes codes = readCodes(*in, hd, r, file, op);
      if (!region && std::int64_t(codes.terms.size()) != hd.termCount)
        formatError(op, path, detail::concat("vitrail:termCount is ", hd.termCount, " but the codes part holds ",
                                             codes.terms.size(), " terms"));
      t = Ltm::fromCodes(cg, hd.channels, std::move(set), std::move(codes.rowStart), std::move(codes.terms),
                         hd.coupling);
    }
    t.metadata() = hd.metadata;
    t.setColorSpace(hd.colorSpace);
    if (region) {
      t.metadata()["region_x0"] = std::int64_t(r.x0);
      t.metadata()["region_y0"] = std::int64_t(r.y0);
    }
    return t;
  });
}

}  // namespace

Ltm loadLtm(const std::string& path) { return loadImpl(path, "loadLtm", nullptr); }

Ltm loadLtmRegion(const std::string& path, int x0, int y0, int width, int height) {
  const Region r{x0, y0, width, height};
  return loadImpl(path, "loadLtmRegion", &r);
}

LtmFileInfo inspectLtm(const std::string& path) {
  const char* op = "inspectLtm";
  FileReader file(path, op);
  ReadRecorder recorder{file};
  const ExrProbe probe = probeExr(file, op);
  ExrIStream is(file);
  return guardedRead(op, file, [&] {
    Imf::MultiPartInputFile in(is, Imf::globalThreadCount(), false);
    const LtmHeader hd = parseHeader(in, file, op);
    LtmFileInfo info;
    info.path = path;
    info.fileBytes = file.size();
    info.headerBytes = probe.tablesEnd;
    info.formatVersion = hd.formatVersion;
    info.kind = hd.kind;
    info.libraryVersion = hd.libraryVersion;
    info.geometry = hd.geometry;
    info.channels = hd.channels;
    info.coupling = hd.coupling;
    info.atomCount = hd.atomCount;
    info.atomWindow = hd.atomWindow;
    info.shift = hd.maxShift;
    info.terms = std::uint64_t(hd.termCount);
    info.colorSpace = hd.colorSpace;
    info.units = hd.units;
    info.metadata = hd.metadata;
    info.attributes = vitrailAttributes(in.header(0));
    if (hd.kind == "dictionary") {
      HeaderReader hr(in.header(0), op, path, "dictionary");
      info.atomCount = hr.integer("vitrail:atomCount");
      info.atomWindow = hr.integer("vitrail:atomWindow");
    }
    for (int p = 0; p < in.parts(); ++p) {
      const Imf::Header& h = in.header(p);
      const ProbedPart& pp = probe.parts[std::size_t(p)];
      LtmFilePart part;
      part.name = h.hasName() ? h.name() : std::string();
      part.type = h.hasType() ? h.type() : std::string();
      part.size = {pp.width(), pp.height()};
      part.tile = {pp.tileX, pp.tileY};
      part.compression = compressionName(h.compression());
      for (auto it = h.channels().begin(); it != h.channels().end(); ++it) {
        const char* t = it.channel().type == Imf::UINT ? "uint" : it.channel().type == Imf::HALF ? "half" : "float";
        part.channels.push_back(std::string(it.name()) + ":" + t);
      }
      part.chunks = pp.chunks;
      part.bytes = pp.bytes;
      info.parts.push_back(std::move(part));
    }
    return info;
  });
}

BandGeometry cropGeometry(const BandGeometry& g, int x0, int y0, int width, int height) {
  const Size2 cam = g.camera();
  if (width < 1 || height < 1 || x0 < 0 || y0 < 0 || x0 > cam.width - width || y0 > cam.height - height)
    throw OutOfRange(detail::concat("cropGeometry: region (x0=", x0, ", y0=", y0, ", width=", width, ", height=",
                                    height, ") is empty or leaves the ", cam.width, "x", cam.height, " camera"));
  if (!g.isAffine()) return g.cropped(x0, y0, {width, height}, 0, 0, g.light());
  const Affine2 m = g.mapping();
  Affine2 a = m;
  // For each light axis, the offsets c for which floor(t(x, y) + c) is the original anchor at
  // every crop pixel form an interval [lo, hi); keep the translated offset when it is safely
  // inside, else move it the least amount inside. For the default scaling the exact positions
  // are multiples of 1 / (2 W_c) (resp. H_c), so the interval is never thinner than that.
  for (int axis = 0; axis < 2; ++axis) {
    const double ca = m.m[3 * axis], cb = m.m[3 * axis + 1];
    const double c0 = ca * x0 + cb * y0 + m.m[3 * axis + 2];
    double lo = -std::numeric_limits<double>::infinity(), hi = std::numeric_limits<double>::infinity();
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x) {
        const Anchor an = g.anchor(x + x0, y + y0);
        const double t = ca * (x + 0.5) + cb * (y + 0.5);
        const double A = axis == 0 ? an.x : an.y;
        lo = std::max(lo, A - t);
        hi = std::min(hi, A + 1 - t);
      }
    if (!(lo < hi))
      throw Error(detail::concat("cropGeometry: no affine map reproduces the anchors of ", g.describe(),
                                 " on the region at (", x0, ", ", y0, ")"));
    const double margin = std::min((hi - lo) / 4, 1e-6);
    a.m[3 * axis + 2] = std::min(std::max(c0, lo + margin), hi - margin);
  }
  BandGeometry out({width, height}, g.light(), g.window(), a);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x)
      if (out.anchor(x, y) != g.anchor(x + x0, y + y0))
        throw Error(detail::concat("cropGeometry: the anchors of ", g.describe(), " at (", x + x0, ", ", y + y0,
                                   ") cannot be reproduced by an affine map in floating point"));
  return out;
}

}  // namespace vitrail
