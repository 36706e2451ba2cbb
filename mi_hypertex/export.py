"""Volume export: a baked medium (:func:`mi_hypertex.bake.bake_volume`) written for other
tools.

* :func:`write_vol` — Mitsuba's ``.vol`` grids (through ``mi.VolumeGrid``) and, beside
  them, ``<stem>_medium.xml``: a scene fragment with the ``heterogeneous`` medium that
  reads them (``to_world``, ``scale`` and the phase function filled in) inside the
  ``cube`` that holds it.  ``<include filename="<stem>_medium.xml"/>`` it in a scene.
  The emission grid (``<stem>_radiance.vol``) is written but not read by the fragment:
  Mitsuba 3.9's ``heterogeneous`` has no emission.
* :func:`write_vdb` — one OpenVDB file (through the ``xuvdb`` package, the ``vdb``
  extra) with the grids Blender's and Houdini's volume import look for:

  ===============  =========  ============================================================
  grid             type       value
  ===============  =========  ============================================================
  ``density``      float      σt in inverse scene units (density · profile(W)): Blender's
                              Principled Volume with Density 1 reproduces the medium
  ``color``        vec3s      the single-scattering albedo (linear RGB)
  ``emission``     vec3s      Le, linear RGB (``emission_scale`` included); media that emit
  ``flame``        float      the luminance of Le; media that emit
  ``temperature``  float      Kelvin; media with a blackbody emission
  ===============  =========  ============================================================

  Every grid is a sparse fog volume: voxels where σt = 0 are inactive (background 0).
  The transform is OpenVDB's voxel-centre convention: index (i, j, k) sits at world
  ``lo + ((i, j, k) + ½) · voxel_size``, the centre of the baked voxel — so the VDB and
  the ``.vol`` describe the same box.

:func:`export_volume` picks the writer by the suffix.  Every file is written under a
temporary name and renamed (:mod:`mi_hypertex.atomic`); the files of one export are
renamed together.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mitsuba as mi
import numpy as np

from .atomic import atomic_output, atomic_outputs
from .bake import BakedVolume, bake_volume

__all__ = ["export_volume", "write_vol", "write_vdb", "vol_paths", "FORMATS", "ExportError"]

#: Output suffixes and their writers.
FORMATS = (".vol", ".vdb")

#: Byte offset of the bounding box in a ``.vol`` header (Mitsuba's documented layout:
#: 'VOL', version byte 3, int32 encoding, int32 x/y/z resolution, int32 channels,
#: 6 float32 xmin ymin zmin xmax ymax zmax, then float32 data, x fastest, channels
#: interleaved).
_VOL_BBOX_OFFSET = 24


class ExportError(ValueError):
    """A volume cannot be exported as asked (format, missing extra, path)."""


def export_volume(medium_or_baked, path, resolution=64) -> list[Path]:
    """Bake ``medium_or_baked`` (a field medium; a :class:`BakedVolume` is written as
    is) and write it to ``path`` (``.vol`` or ``.vdb``).  Returns the files written."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ExportError(f"bake: output '{path}' must end in {' or '.join(FORMATS)}")
    if suffix == ".vdb":
        _import_xuvdb()             # fail before the bake, not after it
    baked = medium_or_baked if isinstance(medium_or_baked, BakedVolume) else \
        bake_volume(medium_or_baked, resolution)
    return write_vol(baked, path) if suffix == ".vol" else [write_vdb(baked, path)]


def vol_paths(path) -> dict[str, Path]:
    """The files :func:`write_vol` writes for ``path``: the σt grid itself, the albedo,
    the radiance (media that emit) and the XML fragment."""
    p = Path(path)
    stem = p.with_suffix("")
    return {"sigma_t": p, "albedo": Path(f"{stem}_albedo.vol"),
            "radiance": Path(f"{stem}_radiance.vol"), "xml": Path(f"{stem}_medium.xml")}


def write_vol(baked: BakedVolume, path, medium_id: str = "baked") -> list[Path]:
    """Write ``baked`` as Mitsuba ``.vol`` grids and the ``heterogeneous`` XML fragment
    that reads them (see :func:`vol_paths` for the names).  The σt grid holds
    profile(W) ∈ [0, 1] and the fragment's ``scale`` the density, as in
    :func:`mi_hypertex.bake.bake_medium`.  The ``.vol`` headers carry the world box.
    Returns the paths written."""
    paths = vol_paths(path)
    grids = {"sigma_t": baked.sigma_t[..., None], "albedo": baked.albedo}
    if baked.emission is not None:
        grids["radiance"] = baked.emission
    dests = [paths[name] for name in grids] + [paths["xml"]]
    with atomic_outputs(*dests) as temps:
        for (name, values), tmp in zip(grids.items(), temps):
            mi.VolumeGrid(np.ascontiguousarray(values, np.float32)).write(str(tmp))
            with open(tmp, "r+b") as f:               # the world box, for other readers
                f.seek(_VOL_BBOX_OFFSET)
                f.write(np.concatenate([baked.lo, baked.hi]).astype("<f4").tobytes())
        with open(temps[-1], "w", encoding="utf-8") as f:
            # Mitsuba 3.9's heterogeneous has no emission input: the radiance grid is
            # written for other tools and named in a comment, not read by the medium.
            f.write(_fragment(baked, {n: paths[n].name for n in grids if n != "radiance"},
                              medium_id, paths["radiance"].name if "radiance" in grids
                              else None))
    return dests


def write_vdb(baked: BakedVolume, path) -> Path:
    """Write ``baked`` as one sparse OpenVDB file (grids and transform in the module
    docstring).  Needs the ``vdb`` extra (``pip install 'mi-hypertex[vdb]'``)."""
    xuvdb = _import_xuvdb()
    active = baked.sigma_t > 0                              # (nz, ny, nx)
    origin = baked.lo + 0.5 * baked.voxel_size               # centre of voxel (0, 0, 0)

    def grid(name, values):
        xyz = np.ascontiguousarray(np.swapaxes(values, 0, 2), np.float32)   # (x, y, z[, 3])
        return xuvdb.VdbGrid.from_dense(
            xyz, voxel_size=tuple(baked.voxel_size), origin_world=tuple(origin),
            background=0.0, name=name, grid_class="fog volume",
            active=np.swapaxes(active, 0, 2))

    grids = [grid("density", baked.density * baked.sigma_t), grid("color", baked.albedo)]
    if baked.emission is not None:
        luminance = baked.emission @ np.array([0.212671, 0.715160, 0.072169], np.float32)
        grids += [grid("emission", baked.emission), grid("flame", luminance)]
    if baked.temperature is not None:
        grids.append(grid("temperature", baked.temperature))
    dest = Path(path)
    with atomic_output(dest) as tmp:
        xuvdb.write_vdb(str(tmp), grids)
    return dest


# -- helpers -------------------------------------------------------------------------

def _import_xuvdb():
    try:
        import xuvdb
    except ImportError as e:
        raise ExportError("bake: writing OpenVDB (.vdb) needs the 'vdb' extra: "
                          "pip install 'mi-hypertex[vdb]' (the xuvdb package)") from e
    return xuvdb


def _fmt(values) -> str:
    return ", ".join(f"{float(v):.9g}" for v in values)


def _phase_xml(phase) -> str:
    if phase is None or phase.class_name() == "IsotropicPhaseFunction":
        return '<phase type="isotropic"/>'
    if phase.class_name() == "HGPhaseFunction":
        g = float(mi.traverse(phase)["g"][0])
        return f'<phase type="hg">\n            <float name="g" value="{g:.9g}"/>\n        </phase>'
    raise ExportError(f"bake: the medium's phase function {phase.class_name()} has no "
                      "XML form here (isotropic and hg have); set it in the fragment by hand")


def _radiance_note(radiance) -> str:
    if radiance is None:
        return ""
    return (f"\n     The emitted radiance Le (RGB) is in {radiance}; Mitsuba 3.9's heterogeneous "
            "medium\n     has no emission input, so it is not read here.")


def _fragment(baked: BakedVolume, files: dict, medium_id: str, radiance=None) -> str:
    size, lo = baked.hi - baked.lo, baked.lo
    xform = (f'<transform name="to_world">\n'
             f'                <scale value="{_fmt(size)}"/>\n'
             f'                <translate value="{_fmt(lo)}"/>\n'
             f'            </transform>')
    volumes = "\n".join(
        f'        <volume type="gridvolume" name="{name}">\n'
        f'            <string name="filename" value={quoteattr(fname)}/>\n'
        f'            {xform}\n'
        f'        </volume>' for name, fname in files.items())
    box = (f'<transform name="to_world">\n'
           f'            <scale value="{_fmt(0.5 * size)}"/>\n'
           f'            <translate value="{_fmt(lo + 0.5 * size)}"/>\n'
           f'        </transform>')
    nx, ny, nz = baked.resolution
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- Written by mi-hypertex (mi_hypertex.export.write_vol): a hypertexture baked on
     {nx}x{ny}x{nz} voxels over [{_fmt(lo)}] .. [{_fmt(baked.hi)}].
     Use it with <include filename="{os.path.basename(files['sigma_t'])[:-4]}_medium.xml"/> in a scene
     (the .vol files are looked up beside that scene), or copy the medium and the
     cube that holds it.  sigma_t holds sigma_t/density in [0, 1]; scale is the density.{_radiance_note(radiance)} -->
<scene version="3.0.0">
    <medium type="heterogeneous" id={quoteattr(medium_id)}>
{volumes}
        <float name="scale" value="{baked.density:.9g}"/>
        {_phase_xml(baked.phase)}
    </medium>
    <shape type="cube" id={quoteattr(medium_id + "_box")}>
        {box}
        <bsdf type="null"/>
        <ref name="interior" id={quoteattr(medium_id)}/>
    </shape>
</scene>
"""
