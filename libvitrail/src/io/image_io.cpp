// SPDX-License-Identifier: Apache-2.0
// Image files through OpenImageIO 2.4. OIIO appears only in this file and image_stack.cpp's
// private helpers (through image_io.h's plain types), never in a public header.
#include "vitrail/io/image_io.h"

#include "vitrail/model/atomic_file.h"

#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cctype>
#include <limits>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <system_error>
#include <unistd.h>

#include "image_channels.h"
#include "vitrail/color/color.h"
#include "vitrail/model/error.h"

namespace fs = std::filesystem;

namespace vitrail {

namespace {

std::string oiioError(const OIIO::ImageInput* in = nullptr) {
  std::string e = in ? in->geterror() : std::string();
  if (e.empty()) e = OIIO::geterror();
  while (!e.empty() && (e.back() == '\n' || e.back() == ' ')) e.pop_back();
  return e.empty() ? "unknown OpenImageIO error" : e;
}

// OIIO says little more than "could not open" for a missing file: check it first.
void checkReadable(const std::string& path) {
  std::error_code ec;
  const auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw IoError("cannot read image '" + path + "': no such file");
  if (fs::is_directory(st)) throw IoError("cannot read image '" + path + "': is a directory, expected an image file");
}

std::unique_ptr<OIIO::ImageInput> openInput(const std::string& path) {
  checkReadable(path);
  OIIO::ImageSpec config;
  config.attribute("oiio:UnassociatedAlpha", 1);  // never premultiply: alpha is dropped or kept as is
  auto in = OIIO::ImageInput::open(path, &config);
  if (!in) throw IoError("cannot read image '" + path + "': " + oiioError());
  const OIIO::ImageSpec& s = in->spec();
  if (s.width <= 0 || s.height <= 0 || s.nchannels <= 0)
    throw IoError(detail::concat("cannot read image '", path, "': empty image (", s.width, "x", s.height, ", ",
                                 s.nchannels, " channel(s))"));
  if (s.depth > 1) throw IoError(detail::concat("cannot read image '", path, "': volume images (depth ", s.depth, ") are not supported"));
  return in;
}

/// Channel count to read: `wanted` (1..file channels) or, for 0, every channel.
int channelsToRead(const std::string& path, const OIIO::ImageSpec& s, int wanted) {
  require(wanted >= 0, "readImage('", path, "'): channels must be >= 0, got ", wanted);
  if (wanted == 0) return s.nchannels;
  require(wanted <= s.nchannels, "readImage('", path, "'): asked for ", wanted, " channel(s) but the file has ",
          s.nchannels);
  return wanted;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

bool storesFloat(const std::string& format) {
  return format == "openexr" || format == "tiff" || format == "hdr" || format == "fits";
}

OIIO::TypeDesc pixelTypeOf(const std::string& path, const std::string& name, const std::string& format) {
  const std::string n = lower(name);
  if (n.empty()) return storesFloat(format) ? OIIO::TypeDesc::FLOAT : OIIO::TypeDesc::UINT8;
  if (n == "float") return OIIO::TypeDesc::FLOAT;
  if (n == "half") return OIIO::TypeDesc::HALF;
  if (n == "uint8") return OIIO::TypeDesc::UINT8;
  if (n == "uint16") return OIIO::TypeDesc::UINT16;
  throw InvalidArgument("writeImage('" + path + "'): unknown pixel type '" + name +
                        "'; expected 'float', 'half', 'uint8', 'uint16' or '' (the format's choice)");
}

template <class T>
std::vector<T> quantised(ConstImageView image) {
  const double top = double(std::numeric_limits<T>::max());
  std::vector<T> out(image.count());
  for (std::size_t i = 0; i < out.size(); ++i) {
    const float v = image.data[i];
    const double c = v > 0.f ? (v < 1.f ? double(v) : 1.0) : 0.0;  // NaN -> 0
    out[i] = T(std::lround(c * top));
  }
  return out;
}


}  // namespace

ImageInfo imageInfo(const std::string& path) {
  auto in = openInput(path);
  const OIIO::ImageSpec& s = in->spec();
  ImageInfo info;
  info.path = path;
  info.format = in->format_name();
  info.size = {s.width, s.height};
  info.channels = s.nchannels;
  info.channelNames = s.channelnames;
  info.alphaChannel = s.alpha_channel;
  info.pixelType = s.format.c_str();
  info.tiled = s.tile_width > 0;
  if (info.tiled) info.tile = {s.tile_width, s.tile_height};
  // What writeImage recorded, where the format keeps custom attributes (EXR); else OIIO's reading.
  info.colorSpace = s.get_string_attribute("vitrail:colorSpace", s.get_string_attribute("oiio:ColorSpace"));
  info.exposureTime = s.get_float_attribute("ExposureTime", 0.f);
  info.fNumber = s.get_float_attribute("FNumber", 0.f);
  info.isoSpeed = s.get_float_attribute("Exif:PhotographicSensitivity", s.get_float_attribute("ISOSpeedRatings", 0.f));
  int n = 1;
  while (in->seek_subimage(n, 0)) ++n;
  info.subimages = n;
  return info;
}

Image readImage(const std::string& path, int channels) {
  auto in = openInput(path);
  const OIIO::ImageSpec& s = in->spec();
  const int C = channelsToRead(path, s, channels);
  Image out(s.height, s.width, C);
  if (!in->read_image(0, 0, 0, C, OIIO::TypeDesc::FLOAT, out.data()))
    throw IoError("cannot read image '" + path + "': " + oiioError(in.get()));
  return out;
}

void readImageRegion(const std::string& path, const Region& region, ImageView out) {
  require(region.width >= 0 && region.height >= 0, "readImageRegion('", path, "'): negative region size (",
          region.width, ", ", region.height, ")");
  require(out.width == region.width && out.height == region.height && out.channels >= 1,
          "readImageRegion('", path, "'): output is (", out.height, ", ", out.width, ", ", out.channels,
          "), the region needs (", region.height, ", ", region.width, ", C >= 1)");
  auto in = openInput(path);
  const OIIO::ImageSpec& s = in->spec();
  const int C = out.channels;
  require(C <= s.nchannels, "readImageRegion('", path, "'): asked for ", C, " channel(s) but the file has ",
          s.nchannels);
  if (out.count()) std::fill(out.data, out.data + out.count(), 0.f);
  const int x0 = std::max(region.x, 0), x1 = std::min(region.x + region.width, s.width);
  const int y0 = std::max(region.y, 0), y1 = std::min(region.y + region.height, s.height);
  if (x1 <= x0 || y1 <= y0) return;

  // The block actually decoded: whole rows (scanline files) or whole tiles (tiled files).
  int bx0 = 0, bx1 = s.width, by0 = y0, by1 = y1;
  bool ok;
  std::vector<float> block;
  if (s.tile_width > 0) {
    const int tw = s.tile_width, th = s.tile_height;
    bx0 = (x0 / tw) * tw;
    bx1 = std::min(((x1 + tw - 1) / tw) * tw, s.width);
    by0 = (y0 / th) * th;
    by1 = std::min(((y1 + th - 1) / th) * th, s.height);
    block.resize(std::size_t(by1 - by0) * (bx1 - bx0) * C);
    ok = in->read_tiles(0, 0, s.x + bx0, s.x + bx1, s.y + by0, s.y + by1, s.z, s.z + std::max(1, s.depth), 0, C,
                        OIIO::TypeDesc::FLOAT, block.data());
  } else {
    block.resize(std::size_t(by1 - by0) * s.width * C);
    ok = in->read_scanlines(0, 0, s.y + by0, s.y + by1, s.z, 0, C, OIIO::TypeDesc::FLOAT, block.data());
  }
  if (!ok) throw IoError(detail::concat("cannot read rows ", y0, "..", y1 - 1, " of image '", path, "': ", oiioError(in.get())));
  const int bw = bx1 - bx0;
  for (int y = y0; y < y1; ++y) {
    const float* src = block.data() + (std::size_t(y - by0) * bw + (x0 - bx0)) * C;
    std::memcpy(out.pixel(y - region.y, x0 - region.x), src, sizeof(float) * std::size_t(x1 - x0) * C);
  }
}

void writeImage(const std::string& path, ConstImageView image, const ImageWriteOptions& options) {
  require(image.width > 0 && image.height > 0 && image.channels > 0, "writeImage('", path,
          "'): expected a non-empty (H, W, C) image, got (", image.height, ", ", image.width, ", ", image.channels, ")");
  require(image.data != nullptr, "writeImage('", path, "'): null image data");
  const fs::path target(path);
  std::error_code ec;
  const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  if (!fs::is_directory(parent, ec)) throw IoError("cannot write image '" + path + "': folder '" + parent.string() + "' does not exist");
  auto out = OIIO::ImageOutput::create(path);
  if (!out) throw IoError("cannot write image '" + path + "': " + oiioError());
  const std::string format = out->format_name();
  const OIIO::TypeDesc type = pixelTypeOf(path, options.pixelType, format);
  OIIO::ImageSpec spec(image.width, image.height, image.channels, type);
  spec.channelnames = io_detail::channelNamesFor(image.channels);
  spec.alpha_channel = (image.channels == 2 || image.channels == 4) ? image.channels - 1 : -1;
  if (!options.compression.empty()) spec.attribute("compression", options.compression);
  if (!options.colorSpace.empty()) {
    spec.attribute("oiio:ColorSpace", options.colorSpace);
    spec.attribute("vitrail:colorSpace", options.colorSpace);  // OIIO does not store oiio:ColorSpace in EXR headers
  }
  if (options.tile > 0 && out->supports("tiles")) spec.tile_width = spec.tile_height = options.tile;

  // Integer codes are made here (clamped, rounded to nearest, NaN -> 0) rather than by OIIO's
  // conversion, so what a code means does not depend on the library version.
  std::vector<std::uint8_t> u8;
  std::vector<std::uint16_t> u16;
  const void* data = image.data;
  OIIO::TypeDesc given = OIIO::TypeDesc::FLOAT;
  if (type == OIIO::TypeDesc::UINT8) {
    u8 = quantised<std::uint8_t>(image);
    data = u8.data();
    given = OIIO::TypeDesc::UINT8;
  } else if (type == OIIO::TypeDesc::UINT16) {
    u16 = quantised<std::uint16_t>(image);
    data = u16.data();
    given = OIIO::TypeDesc::UINT16;
  }
  // Same extension on the temporary: the image library picks the format by it.
  AtomicFile file(path, "writeImage", target.extension().string());
  const std::string& tmp = file.temporary();
  auto fail = [&](const std::string& why) { throw IoError("cannot write image '" + path + "': " + why); };
  if (!out->open(tmp, spec)) fail(out->geterror());
  if (!out->write_image(given, data)) {
    const std::string e = out->geterror();
    out->close();
    fail(e);
  }
  if (!out->close()) fail(out->geterror());
  file.commit();
}

void writePreview(ConstImageView image, const std::string& path, const std::string& colorSpace,
                  const std::string& display, const std::string& view, const ColorConfig* config) {
  require(image.channels >= 1 && image.channels <= 4, "writePreview('", path,
          "'): expected 1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA) channels, got ", image.channels);
  require(image.width > 0 && image.height > 0, "writePreview('", path, "'): empty image");
  const ColorConfig cfg = config ? *config : ColorConfig::current();
  const bool alpha = image.channels == 2 || image.channels == 4;
  const int grey = image.channels <= 2;
  Image rgb(image.height, image.width, alpha ? 4 : 3);
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < image.width; ++x) {
      const float* s = image.pixel(y, x);
      float* d = rgb.view().pixel(y, x);
      for (int c = 0; c < 3; ++c) d[c] = grey ? s[0] : s[c];
      if (alpha) d[3] = s[image.channels - 1];
    }
  cfg.applyDisplay(rgb.view(), colorSpace, display, view);
  ImageWriteOptions o;
  o.pixelType = "uint8";
  o.colorSpace = display;
  writeImage(path, rgb.view(), o);
}

}  // namespace vitrail
