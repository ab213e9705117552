"""Textures on the host: image files, procedural textures, mip chains, cube maps, two-part
mapping and tangents.

A :class:`Texture` is an (H, W, 4) float32 image in linear units, row 0 = the top row of
the file, plus its sampling parameters (wrap modes, filter, border color). Color textures
are decoded from sRGB when loaded; height and normal maps keep their raw values scaled to
[0, 1]. Texture space follows the image: (u, v) = (0, 0) is the top-left corner, v grows
downward (the convention of :mod:`render.primitives`' uvs).

The software rasterizer samples these through ``render/raster/_texture.py``; exporters
that need files call :func:`bake` (or :meth:`Texture.save`).

Examples:
    >>> from render import textures as T
    >>> floor = T.checker(64, 64, squares=8, wrap="repeat", filter="trilinear")
    >>> len(floor.levels())             # 64, 32, ..., 1
    7
    >>> sky = T.sky_cube_map(16)
    >>> [f.data.shape for f in sky.faces][0]
    (16, 16, 4)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Texture", "CubeMap", "load_texture", "load_cube_map", "checker", "noise",
           "bake", "mip_chain", "sky_cube_map", "srgb_to_linear", "linear_to_srgb",
           "planar_uv", "cylindrical_uv", "spherical_uv", "box_uv", "map_uvs",
           "compute_tangents", "with_tangents", "cube_face_texel", "height_to_normal",
           "bricks", "read_image_float", "WRAP_MODES", "FILTERS", "MAPPINGS", "CUBE_FACES"]

WRAP_MODES = ("repeat", "mirrored_repeat", "clamp_to_edge", "clamp_to_border")
FILTERS = ("nearest", "bilinear", "trilinear")
MAPPINGS = ("uv", "planar", "cylindrical", "spherical", "box")
CUBE_FACES = ("px", "nx", "py", "ny", "pz", "nz")  # OpenGL order: +X, -X, +Y, -Y, +Z, -Z


# -- color spaces -------------------------------------------------------------------------------
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB electro-optical transfer function (IEC 61966-2-1), elementwise."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


# -- textures --------------------------------------------------------------------------------------
def _check(value, allowed, what):
    v = str(value).lower()
    if v not in allowed:
        raise ValueError(f"{what} {value!r}: expected one of {list(allowed)}")
    return v


@dataclass(eq=False)
class Texture:
    """A 2-D texture.

    Attributes:
        data: (H, W, 4) float32 linear RGBA (straight alpha), row 0 on top.
        wrap_s, wrap_t: Wrap mode along u / v (:data:`WRAP_MODES`).
        filter: "nearest", "bilinear" or "trilinear" (mipmapped, LINEAR_MIPMAP_LINEAR).
        border: RGBA read outside [0, 1] under "clamp_to_border" (premultiplied on use).
        colorspace: "srgb" (a color texture, decoded when loaded) or "linear" (data).
        path: The file it came from or was baked to (absolute), if any.
        name: A label for messages.
    """

    data: np.ndarray
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    filter: str = "trilinear"
    border: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    colorspace: str = "srgb"
    path: str | None = None
    name: str = "texture"
    _mips: list | None = field(default=None, repr=False)

    def __post_init__(self):
        d = np.asarray(self.data, np.float32)
        if d.ndim == 2:
            d = d[:, :, None]
        if d.ndim != 3 or d.shape[2] not in (1, 2, 3, 4) or d.shape[0] < 1 or d.shape[1] < 1:
            raise ValueError(f"texture {self.name!r}: data must be (H, W), (H, W, 1..4); got "
                             f"{np.asarray(self.data).shape}")
        if d.shape[2] == 1:
            d = np.concatenate([d, d, d, np.ones_like(d)], axis=2)
        elif d.shape[2] == 2:  # luminance + alpha
            d = np.concatenate([d[:, :, :1]] * 3 + [d[:, :, 1:]], axis=2)
        elif d.shape[2] == 3:
            d = np.concatenate([d, np.ones_like(d[:, :, :1])], axis=2)
        self.data = np.ascontiguousarray(d, np.float32)
        self.wrap_s = _check(self.wrap_s, WRAP_MODES, "wrap")
        self.wrap_t = _check(self.wrap_t, WRAP_MODES, "wrap")
        self.filter = _check(self.filter, FILTERS, "filter")
        self.colorspace = _check(self.colorspace, ("srgb", "linear"), "colorspace")
        b = tuple(float(x) for x in self.border)
        if len(b) != 4:
            raise ValueError(f"texture {self.name!r}: border needs RGBA, got {self.border}")
        self.border = b

    @property
    def width(self) -> int:
        return self.data.shape[1]

    @property
    def height(self) -> int:
        return self.data.shape[0]

    def premultiplied(self) -> np.ndarray:
        """The texels as the sampler stores them: color textures premultiplied by alpha
        (so filtering never drags in the color of transparent texels), data as is."""
        if self.colorspace == "linear":
            return self.data
        out = self.data.copy()
        out[:, :, :3] *= out[:, :, 3:4]
        return out

    def levels(self) -> list[np.ndarray]:
        """The mip chain of the stored texels (cached), level 0 first."""
        if self._mips is None:
            self._mips = mip_chain(self.premultiplied())
        return self._mips

    def border_stored(self) -> tuple:
        b = np.asarray(self.border, np.float32)
        if self.colorspace == "srgb":
            b = np.concatenate([b[:3] * b[3], b[3:]])
        return tuple(float(x) for x in b)

    def save(self, path, *, bits: int = 8) -> Path:
        """Write the base image as PNG (sRGB-encoded for color textures); records ``path``."""
        return bake(self, path, bits=bits)


@dataclass(eq=False)
class CubeMap:
    """Six square face textures in OpenGL order +X, -X, +Y, -Y, +Z, -Z. Each face image is
    as seen from the cube's centre under the OpenGL face conventions (s right, t down in
    the file), so face images made for OpenGL / skybox tools load unchanged."""

    faces: list[Texture]
    name: str = "environment"

    def __post_init__(self):
        if len(self.faces) != 6:
            raise ValueError(f"cube map {self.name!r} needs 6 faces, got {len(self.faces)}")
        n = self.faces[0].width
        for f in self.faces:
            if f.width != n or f.height != n:
                raise ValueError(f"cube map {self.name!r}: faces must be square and equal "
                                 f"size; got {[x.data.shape[:2] for x in self.faces]}")
            f.wrap_s = f.wrap_t = "clamp_to_edge"
            f.filter = "bilinear"

    @property
    def size(self) -> int:
        return self.faces[0].width


# -- files -----------------------------------------------------------------------------------------
def _imageio():
    try:
        import imageio.v3 as iio
    except ImportError as exc:  # pragma: no cover - imageio is a dependency
        raise ImportError("reading textures needs imageio: pip install imageio") from exc
    return iio


def read_image_float(path) -> np.ndarray:
    """An image file as (H, W, C) float64 in [0, 1] (8- and 16-bit integer files)."""
    iio = _imageio()
    p = Path(path)
    try:
        img = np.asarray(iio.imread(p))
    except Exception as exc:  # imageio raises several types for unreadable files
        raise ValueError(f"cannot read image '{p}': {exc}") from None
    if img.ndim == 3 and img.shape[2] > 4:  # animated / multi-page: first frame
        img = img[..., :4]
    if img.ndim == 4:
        img = img[0]
    if np.issubdtype(img.dtype, np.integer):
        return img.astype(np.float64) / float(np.iinfo(img.dtype).max)
    return img.astype(np.float64)


def load_texture(path, *, colorspace: str = "srgb", **params) -> Texture:
    """Load a PNG / JPEG / ... file (imageio). ``colorspace="srgb"`` decodes the color
    channels to linear (alpha stays linear); ``"linear"`` keeps the values (height maps,
    normal maps). Further keywords: :class:`Texture` parameters (wrap_s, filter, ...)."""
    colorspace = _check(colorspace, ("srgb", "linear"), "colorspace")
    img = read_image_float(path)
    if img.ndim == 2:
        img = img[:, :, None]
    if colorspace == "srgb":
        c = img.shape[2]
        ncol = 1 if c in (1, 2) else 3
        img = img.copy()
        img[:, :, :ncol] = srgb_to_linear(img[:, :, :ncol])
    return Texture(img.astype(np.float32), colorspace=colorspace, path=str(Path(path).absolute()),
                   name=params.pop("name", Path(path).stem), **params)


def load_cube_map(paths, *, colorspace: str = "srgb", name: str = "environment") -> CubeMap:
    """Six image files in OpenGL face order (+X, -X, +Y, -Y, +Z, -Z), or a directory /
    pattern holding px, nx, py, ny, pz, nz images (``"sky_{}.png"`` is formatted with the
    face names)."""
    if isinstance(paths, (str, Path)):
        s = str(paths)
        if "{}" in s:
            paths = [s.format(f) for f in CUBE_FACES]
        else:
            d = Path(s)
            found = []
            for f in CUBE_FACES:
                hits = sorted(d.glob(f"{f}.*"))
                if not hits:
                    raise ValueError(f"cube map directory '{d}' has no '{f}.*' face image")
                found.append(hits[0])
            paths = found
    paths = list(paths)
    if len(paths) != 6:
        raise ValueError(f"a cube map needs 6 face images (+X, -X, +Y, -Y, +Z, -Z), got "
                         f"{len(paths)}")
    return CubeMap([load_texture(p, colorspace=colorspace) for p in paths], name=name)


def bake(tex: Texture, path, *, bits: int = 8) -> Path:
    """Write a texture's base image to PNG: sRGB-encoded color (straight alpha) for color
    textures, raw values for data textures; 8 or 16 bits. Sets ``tex.path``."""
    from .io import atomic_path

    iio = _imageio()
    d = np.asarray(tex.data, np.float64)
    rgb = linear_to_srgb(d[:, :, :3]) if tex.colorspace == "srgb" else np.clip(d[:, :, :3], 0, 1)
    img = np.concatenate([rgb, np.clip(d[:, :, 3:4], 0, 1)], axis=2)
    if bits == 16:
        out = np.round(img * 65535.0).astype(np.uint16)
    elif bits == 8:
        out = np.round(img * 255.0).astype(np.uint8)
    else:
        raise ValueError("bake: bits must be 8 or 16")
    opaque = bool(np.all(out[:, :, 3] == (65535 if bits == 16 else 255)))
    gray = bool(np.all(out[:, :, 0:1] == out[:, :, 1:3]))
    if opaque:
        out = out[:, :, :1] if gray else out[:, :, :3]
    if bits == 16 and out.ndim == 3 and out.shape[2] > 1:
        if not (gray and opaque):
            raise ValueError("bake: 16-bit PNGs are written for single-channel (height) "
                             "textures only; use bits=8 for color")
    if out.ndim == 3 and out.shape[2] == 1:
        out = out[:, :, 0]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".png") as tmp:
        iio.imwrite(tmp, out, extension=".png")
    tex.path = str(path.absolute())
    return path


# -- mip chains ------------------------------------------------------------------------------------
def mip_chain(level0: np.ndarray) -> list[np.ndarray]:
    """Levels by 2x2 box filtering down to 1 x 1: texel (i, j) of level k+1 is the mean of
    texels (2i..2i+1, 2j..2j+1) of level k. An odd size halves by floor and its last row
    or column joins the last box (a 3-texel mean there)."""
    levels = [np.ascontiguousarray(level0, np.float32)]
    cur = levels[0].astype(np.float64)
    while cur.shape[0] > 1 or cur.shape[1] > 1:
        cur = _halve(_halve(cur, 0), 1)
        levels.append(cur.astype(np.float32))
    return levels


def _halve(a: np.ndarray, axis: int) -> np.ndarray:
    n = a.shape[axis]
    if n == 1:
        return a
    m = n // 2
    a = np.moveaxis(a, axis, 0)
    out = 0.5 * (a[0:2 * m:2] + a[1:2 * m:2])
    if n % 2 == 1:  # fold the odd last row into the last box (3-tap mean)
        out[-1] = (2.0 * out[-1] + a[-1]) / 3.0
    return np.moveaxis(out, 0, axis)


# -- procedural textures ---------------------------------------------------------------------------
def checker(width: int = 64, height: int | None = None, *, squares: int | tuple = 8,
            color0=(0.9, 0.9, 0.9), color1=(0.1, 0.1, 0.1), **params) -> Texture:
    """A checkerboard of ``squares`` cells per side (colors linear RGB or RGBA)."""
    height = width if height is None else height
    sx, sy = (squares, squares) if np.isscalar(squares) else squares
    j, i = np.mgrid[0:height, 0:width]
    odd = ((i * sx // width) + (j * sy // height)) % 2 == 1
    c0 = np.resize(np.asarray(color0, np.float32), 4)
    c1 = np.resize(np.asarray(color1, np.float32), 4)
    if len(color0) == 3:
        c0[3] = 1.0
    if len(color1) == 3:
        c1[3] = 1.0
    data = np.where(odd[:, :, None], c1, c0).astype(np.float32)
    params.setdefault("name", "checker")
    return Texture(data, **params)


def _value_noise(width, height, cells, rng):
    g = rng.random((cells + 1, cells + 1))
    g[-1, :], g[:, -1] = g[0, :], g[:, 0]  # tileable
    y = np.arange(height) / height * cells
    x = np.arange(width) / width * cells
    iy, ix = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = y - iy, x - ix
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)  # smoothstep
    a = g[np.ix_(iy, ix)]
    b = g[np.ix_(iy, ix + 1)]
    c = g[np.ix_(iy + 1, ix)]
    d = g[np.ix_(iy + 1, ix + 1)]
    fx, fy = fx[None, :], fy[:, None]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def noise(width: int = 64, height: int | None = None, *, octaves: int = 4, cells: int = 4,
          seed: int = 0, color0=(0.0, 0.0, 0.0), color1=(1.0, 1.0, 1.0),
          colorspace: str = "linear", **params) -> Texture:
    """Tileable fractal value noise in [0, 1] (octaves of smoothstep-interpolated lattice
    noise, each twice the frequency and half the amplitude), mapped from color0 to color1.
    Linear by default: a height map; pass ``colorspace="srgb"`` for a color texture."""
    height = width if height is None else height
    rng = np.random.default_rng(seed)
    acc = np.zeros((height, width))
    amp, total = 1.0, 0.0
    for o in range(int(octaves)):
        acc += amp * _value_noise(width, height, cells * 2 ** o, rng)
        total += amp
        amp *= 0.5
    h = acc / total
    c0, c1 = np.asarray(color0, np.float64), np.asarray(color1, np.float64)
    data = c0[None, None, :] * (1 - h[:, :, None]) + c1[None, None, :] * h[:, :, None]
    params.setdefault("name", "noise")
    return Texture(data.astype(np.float32), colorspace=colorspace, **params)


def bricks(width: int = 128, height: int | None = None, *, rows: int = 8, cols: int = 4,
           mortar: float = 0.08) -> Texture:
    """A brick-wall height map (1 on bricks, 0 in the mortar, a soft bevel between)."""
    height = width if height is None else height
    y = (np.arange(height) + 0.5) / height * rows
    x = (np.arange(width) + 0.5) / width * cols
    row = np.floor(y).astype(int)
    xs = x[None, :] + 0.5 * (row[:, None] % 2)
    fx = xs - np.floor(xs)
    fy = (y - np.floor(y))[:, None]
    d = np.minimum(np.minimum(fx, 1 - fx) * rows / cols, np.minimum(fy, 1 - fy))
    h = np.clip((d - mortar * 0.5) / (mortar * 0.5), 0.0, 1.0)
    return Texture(h.astype(np.float32), colorspace="linear", name="bricks")


def height_to_normal(height: Texture, scale: float = 1.0) -> Texture:
    """A tangent-space normal map (linear, rgb = (n + 1) / 2) of a height map: the
    stored-perturbation form of the same bump, n = normalize(-k dh/du, -k dh/dv, 1) with
    central differences per uv unit (wrapping as the height map's wrap_s / wrap_t)."""
    h = np.asarray(height.data[:, :, 0], np.float64)
    H, W = h.shape
    if height.wrap_s == "repeat":
        hu = (np.roll(h, -1, 1) - np.roll(h, 1, 1)) * W / 2.0
    else:
        hu = np.gradient(h, axis=1) * W
    if height.wrap_t == "repeat":
        hv = (np.roll(h, -1, 0) - np.roll(h, 1, 0)) * H / 2.0
    else:
        hv = np.gradient(h, axis=0) * H
    n = np.stack([-scale * hu, -scale * hv, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return Texture((0.5 * (n + 1.0)).astype(np.float32), colorspace="linear",
                   wrap_s=height.wrap_s, wrap_t=height.wrap_t, filter="bilinear",
                   name=f"{height.name}_normal")


# -- cube maps -------------------------------------------------------------------------------------
def cube_face_texel(direction) -> tuple[int, float, float]:
    """(face, s, t) of a direction under the OpenGL cube-map conventions (NumPy version of
    the sampler's ``cube_face_st``): face 0..5 = +X, -X, +Y, -Y, +Z, -Z, (s, t) in [0, 1]
    with t = 0 at the first (top) row of the face image."""
    rx, ry, rz = (float(c) for c in direction)
    ax, ay, az = abs(rx), abs(ry), abs(rz)
    if ax >= ay and ax >= az:
        face, sc, tc, ma = (0, -rz, -ry, ax) if rx >= 0 else (1, rz, -ry, ax)
    elif ay >= az:
        face, sc, tc, ma = (2, rx, rz, ay) if ry >= 0 else (3, rx, -rz, ay)
    else:
        face, sc, tc, ma = (4, rx, -ry, az) if rz >= 0 else (5, -rx, -ry, az)
    return face, 0.5 * (sc / ma + 1.0), 0.5 * (tc / ma + 1.0)


def _face_directions(face: int, n: int) -> np.ndarray:
    """Unit direction through each texel centre of a face (inverse of cube_face_texel)."""
    t, s = np.mgrid[0:n, 0:n]
    sc = 2.0 * (s + 0.5) / n - 1.0
    tc = 2.0 * (t + 0.5) / n - 1.0
    one = np.ones_like(sc)
    d = {0: (one, -tc, -sc), 1: (-one, -tc, sc), 2: (sc, one, tc), 3: (sc, -one, -tc),
         4: (sc, -tc, one), 5: (-sc, -tc, -one)}[face]
    d = np.stack(d, axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def sky_cube_map(size: int = 32, *, zenith=(0.15, 0.35, 0.85), horizon=(0.75, 0.85, 0.95),
                 ground=(0.25, 0.22, 0.2), sun_direction=(0.4, 0.6, -0.7),
                 sun_color=(6.0, 5.5, 4.5),
                 sun_size: float = 0.03, name: str = "sky") -> CubeMap:
    """A cube map of a sky gradient: zenith to horizon above (by (1 - y)^3), ground below,
    with a small sun disk (cosine falloff) toward ``sun_direction``. Linear RGB."""
    zen, hor, gnd = (np.asarray(c, np.float64) for c in (zenith, horizon, ground))
    sd = np.asarray(sun_direction, np.float64)
    sd = sd / np.linalg.norm(sd)
    faces = []
    for f in range(6):
        d = _face_directions(f, size)
        y = d[..., 1:2]
        up = np.clip(y, 0.0, 1.0)
        sky = hor + (zen - hor) * (1.0 - (1.0 - up) ** 3)
        below = hor + (gnd - hor) * np.clip(-y * 4.0, 0.0, 1.0)
        c = np.where(y >= 0.0, sky, below)
        cosang = d @ sd
        sun = np.clip((cosang - np.cos(sun_size)) / (1.0 - np.cos(sun_size)), 0.0, 1.0)[..., None]
        c = c + sun * np.asarray(sun_color, np.float64)
        faces.append(Texture(c.astype(np.float32), colorspace="srgb",
                             name=f"{name}_{CUBE_FACES[f]}",
                             wrap_s="clamp_to_edge", wrap_t="clamp_to_edge", filter="bilinear"))
    return CubeMap(faces, name=name)


# -- two-part mapping (NumPy reference of the sampler's per-fragment mapping) ----------------------
def _u_around_y(q: np.ndarray) -> np.ndarray:
    u = np.arctan2(-q[:, 2], q[:, 0]) / (2 * np.pi)
    return np.where(u < 0.0, u + 1.0, u)


def planar_uv(points, *, center=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """Project on the xz plane (along y): u = 1/2 + s x, v = 1/2 - s z (as ``plane()``)."""
    q = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    return np.stack([0.5 + scale * q[:, 0], 0.5 - scale * q[:, 2]], 1).astype(np.float32)


def cylindrical_uv(points, *, center=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """Intermediate cylinder about y: u = atan2(-z, x) / 2 pi in [0, 1), v = 1/2 - s y (as
    ``cylinder()``: u runs counter-clockwise seen from +y, v = 0 at the top)."""
    q = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    return np.stack([_u_around_y(q), 0.5 - scale * q[:, 1]], 1).astype(np.float32)


def spherical_uv(points, *, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Intermediate sphere: u = longitude atan2(-z, x) / 2 pi, v = polar angle / pi from +y
    (as ``sphere()``)."""
    q = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    r = np.maximum(np.linalg.norm(q, axis=1), 1e-20)
    return np.stack([_u_around_y(q), np.arccos(np.clip(q[:, 1] / r, -1, 1)) / np.pi],
                    1).astype(np.float32)


def box_uv(points, normals, *, center=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """Intermediate box: the normal's dominant axis a picks the face; the face is spanned
    by axes a+1, a+2: u = 1/2 + s q[a+1], v = 1/2 - s q[a+2] (as ``box()``, s = 1/edge)."""
    q = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    n = np.abs(np.asarray(normals, np.float64))
    a = np.zeros(len(q), int)
    a[(n[:, 1] > n[:, 0]) & (n[:, 1] >= n[:, 2])] = 1
    a[(n[:, 2] > n[:, 0]) & (n[:, 2] > n[:, 1])] = 2
    k = np.arange(len(q))
    return np.stack([0.5 + scale * q[k, (a + 1) % 3], 0.5 - scale * q[k, (a + 2) % 3]],
                    1).astype(np.float32)


def map_uvs(mode: str, points, normals=None, *, center=(0.0, 0.0, 0.0),
            scale: float = 1.0) -> np.ndarray:
    """Per-vertex uvs by a two-part mapping (for exporters; the rasterizer maps per
    fragment, which also avoids the seam smear of per-vertex cylindrical / spherical uvs)."""
    mode = _check(mode, MAPPINGS[1:], "mapping")
    if mode == "planar":
        return planar_uv(points, center=center, scale=scale)
    if mode == "cylindrical":
        return cylindrical_uv(points, center=center, scale=scale)
    if mode == "spherical":
        return spherical_uv(points, center=center)
    if normals is None:
        raise ValueError("box mapping needs vertex normals")
    return box_uv(points, normals, center=center, scale=scale)


# -- tangents --------------------------------------------------------------------------------------
def compute_tangents(points, normals, uvs, indices) -> np.ndarray:
    """Per-vertex unit tangents along +u: per triangle p_u from its uv edges
    (E1 = du1 p_u + dv1 p_v, E2 = du2 p_u + dv2 p_v), summed per vertex (area-weighted by
    construction), Gram-Schmidt against the vertex normal. Vertices with degenerate uvs
    get any unit vector perpendicular to the normal."""
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    uv = np.asarray(uvs, np.float64)
    tri = np.asarray(indices, np.int64).reshape(-1, 3)
    e1 = p[tri[:, 1]] - p[tri[:, 0]]
    e2 = p[tri[:, 2]] - p[tri[:, 0]]
    d1 = uv[tri[:, 1]] - uv[tri[:, 0]]
    d2 = uv[tri[:, 2]] - uv[tri[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    pu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv[:, None]
    # weight by area: |e1 x e2| / |p_u| ... keep p_u * |det| so the sum is area-weighted
    pu = pu * np.abs(det)[:, None]
    t = np.zeros_like(p)
    for k in range(3):
        np.add.at(t, tri[:, k], pu)
    t = t - n * np.sum(n * t, axis=1, keepdims=True)
    ln = np.linalg.norm(t, axis=1)
    bad = ln < 1e-12
    if np.any(bad):
        alt = np.where(np.abs(n[bad, 0:1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        alt = alt - n[bad] * np.sum(n[bad] * alt, axis=1, keepdims=True)
        t[bad] = alt
        ln[bad] = np.linalg.norm(alt, axis=1)
    return (t / ln[:, None]).astype(np.float32)


def with_tangents(mesh):
    """Give a :class:`render.frame.MeshDrawable` per-vertex tangents from its uvs (host
    computation, :func:`compute_tangents`), so bump / normal maps get a smooth frame
    instead of the per-triangle one the fragment stage derives. Returns ``mesh``."""
    import warp as wp

    if mesh.uvs is None:
        raise ValueError(f"mesh {mesh.name!r} has no uvs to compute tangents from")
    pts = mesh.points.numpy()
    idx = mesh.indices.numpy()
    if mesh.normals is not None:
        nrm = mesh.normals.numpy()
    else:  # area-weighted face normals summed per vertex
        tri = idx.reshape(-1, 3)
        fn = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
        nrm = np.zeros_like(pts)
        for k in range(3):
            np.add.at(nrm, tri[:, k], fn)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
    t = compute_tangents(pts, nrm, mesh.uvs.numpy(), idx)
    mesh.tangents = wp.array(t, dtype=wp.vec3, device=mesh.points.device)
    return mesh

