"""Per-zone transmitted solar radiation and canopy light by ray casting in the MuJoCo scene.

Method (see ``docs/scene.md`` for the full statement and its limits):

* **Direct beam.** Each canopy plane carries a grid of points at cell centres. All rays of a
  call start from one point ``S`` placed ``R`` = 100 km toward the sun from the scene centre
  and end on the canopy points; over a facility of a few hundred metres the rays are parallel
  to within about 2e-3 rad. Casting from one point lets ``mujoco.mj_multiRay`` trace every ray of a
  pass in one C call.
* **Transmissive layers by segments.** A pass returns each ray's first hit. An opaque hit
  (structure, equipment, another canopy plane, a blackout screen) ends the ray with
  transmittance 0; a hit on a glazing or screen geom multiplies the ray's transmittance by
  that geom's transmissivity, and the ray is traced again with that geom's optical layer
  (the geom itself, or all coplanar roof panels of its zone) moved to the reserved geom group 5,
  which the ray filter excludes, so the next pass finds the next surface along the same line.
  Rays are grouped by the sequence of layers they crossed, one ``mj_multiRay`` per group
  (``mj_ray`` one by one for groups of at most :data:`SINGLE_RAY_MAX` rays). A ray whose first
  hit lies at (or within 0.1 mm of) its end point reached the canopy. A screen hit outside its
  zone's footprint is the stowed part and transmits fully. Broad phase: a zone's rays see only
  geoms whose bounds meet the zone's canopy box swept toward the sun.
* **Diffuse.** Isotropic sky (Liu & Jordan 1960): the transmitted diffuse irradiance on a
  horizontal canopy is ``DHI * V`` with ``V = (1/pi) * integral T(w) cos(theta) dw`` over the
  upper hemisphere, ``T`` the transmittance along direction ``w``. ``V`` is estimated with a
  fixed stratified cosine-weighted set of directions cast (``mj_multiRay`` from each point)
  from a few sample points per zone; it depends only on the geometry and mechanism positions,
  so it is cached per zone until one of the zone's own mechanisms moves by more than 2 % of
  its travel.
* **LED.** Mean PPFD on a plane = dimming * count * power * efficacy * capture_fraction / area;
  the minimum is the mean times the fixtures' uniformity (min/mean) ratio.

Sun angles follow pvlib: zenith from the vertical, azimuth clockwise from north, in degrees;
the scene has x east, y north, so the unit vector toward the sun is
``(sin z sin a, sin z cos a, cos z)``.

References
----------
.. [1] B. Y. H. Liu and R. C. Jordan, "The interrelationship and characteristic distribution of
   direct, diffuse and total solar radiation," Solar Energy, vol. 4, no. 3, pp. 1-19, 1960.
.. [2] J. A. Duffie and W. A. Beckman, Solar Engineering of Thermal Processes, 4th ed. Wiley,
   2013, eq. (1.6.5) (beam on a horizontal surface, DNI cos(theta_z)).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from twin.errors import DomainError, SimulationError
from twin.scene.mjcf import GROUP_HIDDEN, Scene

#: Distance from the scene centre to the ray origin toward the sun [m].
SUN_DISTANCE_M = 1.0e5
#: A hit closer than this to a ray's end point counts as reaching the end point [m].
END_TOLERANCE_M = 1.0e-4
#: Height above a canopy surface of the origin of sky-view rays [m].
SKY_ORIGIN_LIFT_M = 1.0e-3
#: Most transmissive surfaces one ray may cross before tracing gives up [-].
MAX_CROSSINGS = 16
#: Groups of at most this many rays are cast one by one with ``mj_ray`` [-].
SINGLE_RAY_MAX = 8
#: Mechanism movement (fraction of travel) that makes a zone's cached sky view stale [-].
SKY_REFRESH_TOLERANCE = 0.02
_RAY_GROUPS = np.array([1 if g != GROUP_HIDDEN else 0 for g in range(6)], dtype=np.uint8)


def sun_vector(zenith_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector from the scene toward the sun (x east, y north, z up).

    Parameters
    ----------
    zenith_deg : float
        Solar zenith angle [deg].
    azimuth_deg : float
        Solar azimuth, clockwise from north [deg].

    Returns
    -------
    numpy.ndarray
        Shape ``(3,)`` [-].
    """
    z, a = np.deg2rad(zenith_deg), np.deg2rad(azimuth_deg)
    return np.array([np.sin(z) * np.sin(a), np.sin(z) * np.cos(a), np.cos(z)])


def cosine_hemisphere(n_rings: int, n_sectors: int) -> np.ndarray:
    """Stratified cosine-weighted directions over the upper hemisphere.

    Stratum centres of ``u1 = sin^2(theta)`` (uniform for cosine weighting) and azimuth,
    alternate rings rotated by half a sector. Each direction carries weight ``1/N`` in
    ``(1/pi) * integral f cos(theta) dw``.

    Parameters
    ----------
    n_rings, n_sectors : int
        Strata in ``sin^2(theta)`` and in azimuth [-].

    Returns
    -------
    numpy.ndarray
        Shape ``(n_rings * n_sectors, 3)`` unit vectors with z > 0.
    """
    u1 = (np.arange(n_rings) + 0.5) / n_rings
    phi = 2 * np.pi * (np.arange(n_sectors)[None, :] + 0.5 * (1 + np.arange(n_rings)[:, None] % 2))
    phi = phi / n_sectors
    r = np.sqrt(u1)[:, None]
    z = np.sqrt(1.0 - u1)[:, None]
    out = np.stack(np.broadcast_arrays(r * np.cos(phi), r * np.sin(phi), z), axis=-1)
    return out.reshape(-1, 3)


@dataclass(frozen=True)
class LightResult:
    """Per-zone light on the canopy; every array has shape ``(n_zones,)``.

    Attributes
    ----------
    beam_fraction : numpy.ndarray
        Canopy-area-weighted mean transmittance of the direct beam [-] (0 where blocked,
        the product of crossed transmissivities elsewhere).
    direct_w_m2 : numpy.ndarray
        Transmitted direct irradiance on the canopy, DNI cos(zenith) * beam_fraction [W m⁻²].
    sky_view : numpy.ndarray
        Transmitted fraction of isotropic diffuse irradiance [-].
    diffuse_w_m2 : numpy.ndarray
        Transmitted diffuse irradiance on the canopy, DHI * sky_view [W m⁻²].
    led_ppfd_umol_m2_s : numpy.ndarray
        Mean LED PPFD on the canopy [µmol m⁻² s⁻¹].
    led_ppfd_min_umol_m2_s : numpy.ndarray
        Lowest LED PPFD on any of the zone's planes: plane mean times the fixtures'
        uniformity (min/mean) ratio [µmol m⁻² s⁻¹].
    canopy_area_m2 : numpy.ndarray
        Total canopy plane area of the zone, all tiers [m²].
    """

    beam_fraction: np.ndarray
    direct_w_m2: np.ndarray
    sky_view: np.ndarray
    diffuse_w_m2: np.ndarray
    led_ppfd_umol_m2_s: np.ndarray
    led_ppfd_min_umol_m2_s: np.ndarray
    canopy_area_m2: np.ndarray

    @property
    def transmitted_w_m2(self) -> np.ndarray:
        """Direct plus diffuse irradiance on the canopy [W m⁻²]."""
        return self.direct_w_m2 + self.diffuse_w_m2


class LightModel:
    """Ray-cast light for every zone of a scene.

    Parameters
    ----------
    scene : Scene
        The compiled scene.
    data : mujoco.MjData or None
        The state whose mechanism positions are traced (share the one of
        :class:`~twin.scene.mechanisms.Mechanisms`); a fresh one when None.
    rays_per_zone : int
        Target number of direct-beam grid points per zone, shared among its canopy planes by
        area (at least one per plane) [-].
    sky_points_per_zone : int
        Canopy points per zone from which sky-view rays are cast [-].
    sky_rings, sky_sectors : int
        Strata of the sky-view direction set (:func:`cosine_hemisphere`) [-].
    """

    def __init__(
        self,
        scene: Scene,
        data: mujoco.MjData | None = None,
        *,
        rays_per_zone: int = 256,
        sky_points_per_zone: int = 3,
        sky_rings: int = 4,
        sky_sectors: int = 12,
    ) -> None:
        if rays_per_zone < 1 or sky_points_per_zone < 1 or sky_rings < 1 or sky_sectors < 1:
            raise DomainError(
                "LightModel: rays_per_zone, sky_points_per_zone, sky_rings, sky_sectors expected "
                f">= 1, found {rays_per_zone}, {sky_points_per_zone}, {sky_rings}, {sky_sectors}"
            )
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model) if data is None else data
        nz = len(scene.layout.zones)
        self.n_zones = nz
        planes = scene.canopy
        plane_zone = np.array([p.zone_index for p in planes], dtype=np.int64)
        plane_area = np.array([p.area_m2 for p in planes])
        self.canopy_area_m2 = np.bincount(plane_zone, weights=plane_area, minlength=nz)
        pts, w, pz, pp = [], [], [], []
        for k, p in enumerate(planes):
            x_lo, x_hi, y_lo, y_hi = p.bounds_m
            share = rays_per_zone * p.area_m2 / self.canopy_area_m2[p.zone_index]
            aspect = (x_hi - x_lo) / (y_hi - y_lo)
            nx = max(1, int(round(np.sqrt(share * aspect))))
            ny = max(1, int(round(share / nx)))
            gx = x_lo + (np.arange(nx) + 0.5) * (x_hi - x_lo) / nx
            gy = y_lo + (np.arange(ny) + 0.5) * (y_hi - y_lo) / ny
            xx, yy = np.meshgrid(gx, gy, indexing="ij")
            pts.append(np.column_stack([xx.ravel(), yy.ravel(), np.full(nx * ny, p.z_m)]))
            w.append(np.full(nx * ny, p.area_m2 / (nx * ny)))
            pz.append(np.full(nx * ny, p.zone_index))
            pp.append(np.full(nx * ny, k))
        self.points = np.concatenate(pts) if pts else np.zeros((0, 3))
        self.point_weight = np.concatenate(w) if w else np.zeros(0)
        self.point_zone = np.concatenate(pz).astype(np.int64) if pz else np.zeros(0, np.int64)
        self.point_plane = np.concatenate(pp).astype(np.int64) if pp else np.zeros(0, np.int64)
        open_zone = np.array([not scene.zone_is_closed_opaque(i) for i in range(nz)], dtype=bool)
        self._traced = open_zone[self.point_zone] if len(self.point_zone) else np.zeros(0, bool)
        # sky-view sample points: evenly spaced through each open zone's point list
        sky = []
        for zi in np.flatnonzero(open_zone):
            idx = np.flatnonzero(self.point_zone == zi)
            if len(idx):
                take = np.unique(np.linspace(0, len(idx) - 1, sky_points_per_zone).round())
                sky.append(idx[take.astype(np.int64)])
        self._sky_idx = np.concatenate(sky) if sky else np.zeros(0, np.int64)
        self._sky_dirs = cosine_hemisphere(sky_rings, sky_sectors)
        self._sky_view = np.zeros(nz)
        self._sky_done = np.zeros(nz, dtype=bool)
        mechs = scene.mechanisms
        m = self.model
        self._mech_qadr = np.array(
            [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, k.joint_name)]
             for k in mechs], dtype=np.int64)
        self._mech_full = np.array([k.full_travel for k in mechs], dtype=float)
        self._mech_zone = np.array([k.zone_index for k in mechs], dtype=np.int64)
        self._sky_pos = np.zeros(len(mechs))
        lo = self.points.min(axis=0) if len(self.points) else np.zeros(3)
        hi = self.points.max(axis=0) if len(self.points) else np.zeros(3)
        self._centre = (lo + hi) / 2
        # LEDs: per-plane photon flux density at full output
        flux = np.array([p.leds.photon_flux_umol_s * p.leds.capture_fraction if p.leds else 0.0
                         for p in planes])
        unif = np.array([p.leds.uniformity if p.leds else 1.0 for p in planes])
        self._plane_zone, self._plane_area = plane_zone, plane_area
        self._plane_flux, self._plane_unif = flux, unif

    # ------------------------------------------------------------------ tracing
    def _trace(
        self,
        origin: np.ndarray,
        dirs: np.ndarray,
        max_dist: np.ndarray,
        candidates: np.ndarray | None = None,
    ) -> np.ndarray:
        """Transmittance along rays ``origin + s * dirs``, ``0 <= s < max_dist``.

        ``candidates`` (boolean per geom) is a broad phase: geoms outside it are moved to the
        hidden group for the whole trace, so MuJoCo skips them cheaply.
        """
        n = len(dirs)
        if n == 0:
            return np.ones(0)
        groups = self.model.geom_group
        if candidates is None:
            return self._trace_passes(origin, dirs, max_dist)
        saved = groups.copy()
        groups[~candidates] = GROUP_HIDDEN
        try:
            return self._trace_passes(origin, dirs, max_dist)
        finally:
            groups[:] = saved

    def _geom_aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds of every (box) geom at the current state [m]."""
        d = self.data
        rot = np.abs(d.geom_xmat.reshape(-1, 3, 3))
        half = np.einsum("gij,gj->gi", rot, self.model.geom_size)
        return d.geom_xpos - half, d.geom_xpos + half

    def _trace_passes(self, origin: np.ndarray, dirs: np.ndarray, max_dist: np.ndarray):
        m, d = self.model, self.data
        n = len(dirs)
        trans = np.ones(n)
        origin = np.ascontiguousarray(origin, dtype=np.float64)
        dirs = np.ascontiguousarray(dirs, dtype=np.float64)
        groups = m.geom_group
        tau, clip, layer = self.scene.geom_tau, self.scene.geom_clip, self.scene.geom_layer
        cutoff = float(np.max(np.where(np.isfinite(max_dist), max_dist, 0.0))) + 1.0e4
        stack: list[tuple[np.ndarray, tuple[int, ...]]] = [(np.arange(n), ())]
        one = np.empty(1, dtype=np.int32)
        while stack:
            idx, hidden = stack.pop()
            if len(hidden) > MAX_CROSSINGS:
                raise SimulationError(
                    f"ray trace: crossings per ray expected <= {MAX_CROSSINGS}, found more"
                )
            k = len(idx)
            gid = np.empty(k, dtype=np.int32)
            dist = np.empty(k, dtype=np.float64)
            hid = np.flatnonzero(np.isin(layer, hidden)) if hidden else np.zeros(0, np.int64)
            saved = groups[hid].copy()
            groups[hid] = GROUP_HIDDEN
            try:
                if k <= SINGLE_RAY_MAX:
                    # mj_multiRay prepares every geom per call; for a few rays mj_ray is cheaper
                    for j, r in enumerate(idx):
                        dist[j] = mujoco.mj_ray(m, d, origin, dirs[r], _RAY_GROUPS, 1, -1, one)
                        gid[j] = one[0]
                else:
                    mujoco.mj_multiRay(m, d, origin, np.ascontiguousarray(dirs[idx]).ravel(),
                                       _RAY_GROUPS, 1, -1, gid, dist, None, k, cutoff)
            finally:
                groups[hid] = saved
            hit = (gid >= 0) & (dist < max_dist[idx] - END_TOLERANCE_M)
            if not np.any(hit):
                continue
            ri, g, s = idx[hit], gid[hit].astype(np.int64), dist[hit]
            p = origin + s[:, None] * dirs[ri]
            c = clip[g]
            inside = (p[:, 0] >= c[:, 0]) & (p[:, 0] <= c[:, 1]) & (p[:, 1] >= c[:, 2]) & (
                p[:, 1] <= c[:, 3]
            )
            eff = np.where(inside, tau[g], 1.0)
            trans[ri] *= eff
            go_on = eff > 0.0
            lay = layer[g]
            for key in np.unique(lay[go_on]):
                stack.append((ri[go_on & (lay == key)], (*hidden, int(key))))
        return trans

    def point_beam_transmittance(self, *, zenith_deg: float, azimuth_deg: float) -> np.ndarray:
        """Direct-beam transmittance at every canopy grid point, shape ``(n_points,)`` [-].

        Points in closed opaque (indoor) zones are 0 without tracing.
        """
        out = np.zeros(len(self.points))
        if zenith_deg >= 90.0 or not np.any(self._traced):
            return out
        mujoco.mj_kinematics(self.model, self.data)
        u = sun_vector(zenith_deg, azimuth_deg)
        sun = self._centre + SUN_DISTANCE_M * u
        lo, hi = self._geom_aabb()
        z_top = float(hi[:, 2].max())
        stowed = self._stowed_screens(lo, hi)
        for zi in np.unique(self.point_zone[self._traced]):
            sel = np.flatnonzero(self._traced & (self.point_zone == zi))
            pts = self.points[sel]
            # broad phase: geoms whose bounds meet the canopy box swept toward the sun
            c_lo, c_hi = pts.min(axis=0), pts.max(axis=0)
            shift = u * (z_top - c_lo[2]) / u[2]
            s_lo = np.minimum(c_lo, c_lo + shift) - 1e-3
            s_hi = np.maximum(c_hi, c_hi + shift) + 1e-3
            cand = np.all((lo <= s_hi) & (hi >= s_lo), axis=1) & ~stowed
            vec = pts - sun
            length = np.linalg.norm(vec, axis=1)
            out[sel] = self._trace(sun, vec / length[:, None], length, cand)
        return out

    def _stowed_screens(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Mask of screen geoms lying wholly outside their clip rectangle (fully stowed)."""
        c = self.scene.geom_clip
        clipped = np.isfinite(c[:, 0])
        outside = (hi[:, 0] <= c[:, 0]) | (lo[:, 0] >= c[:, 1]) | (hi[:, 1] <= c[:, 2]) | (
            lo[:, 1] >= c[:, 3]
        )
        return clipped & outside

    def _zone_mechanism_positions(self) -> np.ndarray:
        return self.data.qpos[self._mech_qadr] / self._mech_full

    def sky_view(self) -> np.ndarray:
        """Per-zone transmitted fraction of isotropic diffuse irradiance, ``(n_zones,)`` [-].

        A zone's value is recomputed when one of its own mechanisms has moved by more than
        :data:`SKY_REFRESH_TOLERANCE` of its travel since the zone was last computed (or on
        the first call); neighbours' mechanisms do not trigger a refresh.
        """
        d = self.data
        pos = self._zone_mechanism_positions()
        stale = ~self._sky_done.copy()
        if len(pos):
            moved = np.abs(pos - self._sky_pos) > SKY_REFRESH_TOLERANCE
            stale[np.unique(self._mech_zone[moved])] = True
        todo = [i for i in self._sky_idx if stale[self.point_zone[i]]]
        if todo:
            mujoco.mj_kinematics(self.model, d)
            lo, hi = self._geom_aabb()
            cand = ~self._stowed_screens(lo, hi)
            far = np.full(len(self._sky_dirs), np.inf)
            num, den = np.zeros(self.n_zones), np.zeros(self.n_zones)
            for i in todo:
                origin = self.points[i] + np.array([0.0, 0.0, SKY_ORIGIN_LIFT_M])
                v = float(np.mean(self._trace(origin, self._sky_dirs, far, cand)))
                zi = self.point_zone[i]
                num[zi] += self.point_weight[i] * v
                den[zi] += self.point_weight[i]
            done = den > 0
            self._sky_view[done] = num[done] / den[done]
            self._sky_done[stale] = True
            zone_moved = stale[self._mech_zone] if len(pos) else np.zeros(0, bool)
            self._sky_pos[zone_moved] = pos[zone_moved]
        return self._sky_view.copy()

    # ------------------------------------------------------------------ results
    def compute(
        self,
        *,
        zenith_deg: float,
        azimuth_deg: float,
        dni_w_m2: float,
        dhi_w_m2: float,
        led_dimming: float | np.ndarray = 1.0,
    ) -> LightResult:
        """Per-zone canopy light for one sun position and sky state.

        Parameters
        ----------
        zenith_deg, azimuth_deg : float
            Solar position [deg] (pvlib convention; see :func:`sun_vector`).
        dni_w_m2 : float
            Direct normal irradiance outside [W m⁻²].
        dhi_w_m2 : float
            Diffuse horizontal irradiance outside [W m⁻²].
        led_dimming : float or array of shape (n_zones,)
            LED output as a fraction of full output, per zone [-].

        Returns
        -------
        LightResult
        """
        if dni_w_m2 < 0 or dhi_w_m2 < 0:
            raise DomainError(
                f"compute: dni_w_m2 and dhi_w_m2 expected >= 0 W/m², found {dni_w_m2}, {dhi_w_m2}"
            )
        dim = np.broadcast_to(np.asarray(led_dimming, dtype=float), (self.n_zones,))
        if np.any((dim < 0) | (dim > 1)):
            raise DomainError(f"compute: led_dimming expected in [0, 1], found {led_dimming!r}")
        nz = self.n_zones
        t = self.point_beam_transmittance(zenith_deg=zenith_deg, azimuth_deg=azimuth_deg)
        num = np.bincount(self.point_zone, weights=self.point_weight * t, minlength=nz)
        den = np.bincount(self.point_zone, weights=self.point_weight, minlength=nz)
        beam = np.zeros(nz)
        np.divide(num, den, out=beam, where=den > 0)
        cosz = max(float(np.cos(np.deg2rad(zenith_deg))), 0.0)
        sky = self.sky_view()
        plane_ppfd = self._plane_flux * dim[self._plane_zone] / self._plane_area
        a = self._plane_area
        ppfd = np.zeros(nz)
        np.divide(np.bincount(self._plane_zone, weights=a * plane_ppfd, minlength=nz),
                  self.canopy_area_m2, out=ppfd, where=self.canopy_area_m2 > 0)
        ppfd_min = np.full(nz, np.inf)
        np.minimum.at(ppfd_min, self._plane_zone, plane_ppfd * self._plane_unif)
        ppfd_min[~np.isfinite(ppfd_min)] = 0.0
        return LightResult(
            beam_fraction=beam,
            direct_w_m2=dni_w_m2 * cosz * beam,
            sky_view=sky,
            diffuse_w_m2=dhi_w_m2 * sky,
            led_ppfd_umol_m2_s=ppfd,
            led_ppfd_min_umol_m2_s=ppfd_min,
            canopy_area_m2=self.canopy_area_m2.copy(),
        )
