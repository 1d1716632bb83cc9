// SPDX-License-Identifier: Apache-2.0
// The "dictionary" part: K atoms of w × w as a near-square FLOAT mosaic, so that a viewer shows
// the whole dictionary at once.
#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfIntAttribute.h>
#include <ImfPartType.h>
#include <ImfTileDescription.h>
#include <ImfTiledInputPart.h>
#include <ImfTiledOutputPart.h>

#include <cmath>

#include "exr_support.h"

namespace vitrail::io_detail {

int atomColumns(int count) {
  int cols = int(std::ceil(std::sqrt(double(count))));
  while (cols > 1 && std::int64_t(cols - 1) * (cols - 1) >= count) --cols;  // guard sqrt rounding
  while (std::int64_t(cols) * cols < count) ++cols;
  return std::max(cols, 1);
}

namespace {
int mosaicTileEdge(int requested, int window) {
  // A whole number of atoms (or windows) per tile, so that a block never straddles tiles.
  const int perTile = std::max(1, (requested + window - 1) / window);
  return std::min(perTile * window, 1024);
}
}  // namespace

Imf::Header atomMosaicHeader(int count, int window, const LtmFileOptions& options) {
  const int cols = atomColumns(count), rows = (count + cols - 1) / cols;
  require(std::int64_t(cols) * window < kMaxDimension && std::int64_t(rows) * window < kMaxDimension,
          "dictionary of ", count, " atoms of ", window, "x", window, " is too large for one file");
  Imf::Header h(cols * window, rows * window);
  h.setName("dictionary");
  h.setType(Imf::TILEDIMAGE);
  const int te = mosaicTileEdge(options.mosaicTile, window);
  h.setTileDescription(Imf::TileDescription(te, te, Imf::ONE_LEVEL));
  h.compression() = Imf::Compression(exrCompression(options.compression, false));
  h.channels().insert("Y", Imf::Channel(Imf::FLOAT));
  h.insert("vitrail:atomCount", Imf::IntAttribute(count));
  h.insert("vitrail:atomWindow", Imf::IntAttribute(window));
  h.insert("vitrail:atomColumns", Imf::IntAttribute(cols));
  return h;
}

void writeAtomMosaic(Imf::MultiPartOutputFile& out, int part, int count, int window, const float* atoms) {
  Imf::TiledOutputPart tp(out, part);
  const Imath::Box2i dw = tp.header().dataWindow();
  const int width = dw.max.x + 1, height = dw.max.y + 1, cols = width / window;
  std::vector<float> mosaic(std::size_t(width) * height, 0.f);
  for (int k = 0; k < count; ++k) {
    const int gx = k % cols, gy = k / cols;
    for (int i = 0; i < window; ++i)
      for (int j = 0; j < window; ++j)
        mosaic[std::size_t(gy * window + i) * width + gx * window + j] = atoms[(std::size_t(k) * window + i) * window + j];
  }
  Imf::FrameBuffer fb;
  fb.insert("Y", Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(mosaic.data()), sizeof(float),
                            sizeof(float) * std::size_t(width)));
  tp.setFrameBuffer(fb);
  tp.writeTiles(0, tp.numXTiles() - 1, 0, tp.numYTiles() - 1);
}

std::vector<float> readAtomMosaic(Imf::MultiPartInputFile& in, int part, FileReader& file, const char* op,
                                  int& count, int& window) {
  const Imf::Header& h = in.header(part);
  HeaderReader hr(h, op, file.path(), "dictionary");
  count = hr.integer("vitrail:atomCount");
  window = hr.integer("vitrail:atomWindow");
  const int cols = hr.integer("vitrail:atomColumns");
  if (count < 1 || window < 1 || window % 2 == 0 || window > 1023 || cols < 1 || cols > count)
    hr.fail(detail::concat("invalid atom count ", count, ", window ", window, " or columns ", cols));
  const std::int64_t rows = (std::int64_t(count) + cols - 1) / cols;
  const Imath::Box2i dw = h.dataWindow();
  if (dw.min.x != 0 || dw.min.y != 0 || std::int64_t(dw.max.x) + 1 != std::int64_t(cols) * window ||
      std::int64_t(dw.max.y) + 1 != rows * window)
    hr.fail(detail::concat("data window does not hold ", count, " atoms of ", window, "x", window, " in ", cols,
                           " columns"));
  const Imf::ChannelList& ch = h.channels();
  const Imf::Channel* y = ch.findChannel("Y");
  int nch = 0;
  for (auto it = ch.begin(); it != ch.end(); ++it) ++nch;
  if (!y || nch != 1 || y->type != Imf::FLOAT || y->xSampling != 1 || y->ySampling != 1)
    hr.fail("expected exactly one FLOAT channel \"Y\"");
  if (!losslessCompression(h.compression())) hr.fail("lossy compression " + compressionName(h.compression()));
  const int width = dw.max.x + 1, height = dw.max.y + 1;
  checkDeclaredSize(std::uint64_t(width) * height * 4, file, op, "the atom mosaic");

  Imf::TiledInputPart tp(in, part);
  std::vector<float> mosaic(std::size_t(width) * height);
  Imf::FrameBuffer fb;
  fb.insert("Y", Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(mosaic.data()), sizeof(float),
                            sizeof(float) * std::size_t(width)));
  tp.setFrameBuffer(fb);
  tp.readTiles(0, tp.numXTiles() - 1, 0, tp.numYTiles() - 1);

  std::vector<float> atoms(std::size_t(count) * window * window);
  for (int gy = 0; gy < rows; ++gy)
    for (int gx = 0; gx < cols; ++gx) {
      const std::int64_t k = std::int64_t(gy) * cols + gx;
      for (int i = 0; i < window; ++i)
        for (int j = 0; j < window; ++j) {
          const float v = mosaic[std::size_t(gy * window + i) * width + gx * window + j];
          if (k < count) atoms[(std::size_t(k) * window + i) * window + j] = v;
          else if (v != 0.f) hr.fail("mosaic cells after the last atom must be 0");
        }
    }
  return atoms;
}

void checkDeclaredSize(std::uint64_t bytes, FileReader& file, const char* op, const std::string& what) {
  if (bytes / kMaxExpansion > file.size() + kExpansionSlack / kMaxExpansion)
    formatError(op, file.path(), detail::concat("corrupt or truncated: ", what, " declares ", bytes,
                                                " bytes of data, more than a ", file.size(),
                                                "-byte file can hold under lossless compression"));
}

}  // namespace vitrail::io_detail
