"""Marker-based (MB) and functional (FC) hip and knee calibration of one subject (pure NumPy).

No file I/O and no OpenSim here: marker trajectories in (:class:`kneepipe.io.trc.MarkerTrial`
arrays), joint centres and axes out, each expressed in the segments' cluster frames and in the
OpenSim model's body frames.

Frames
------
static-lab
    The lab frame of the static trial. Every cluster's local frame is the static-lab frame: a
    cluster pose ``(R, t)`` of a walking frame maps static-lab coordinates of that cluster to the
    lab of that frame, so a point fixed in two segments at the static pose has the same local
    coordinates in both (mm).
pelvis (anatomical, for the regressions)
    Origin at the ASIS midpoint, z from the left to the right ASIS, x anterior (perpendicular to
    z, in the plane of the ASIS and the sacral marker), y = z x x superior (Harrington et al.
    2007; Pietersma 2014, Appendix C1).
model bodies
    The OpenSim bodies (pelvis, femur_<s>, tibia_<s>) in metres. The static-lab -> body map is
    the least-squares rigid fit of the static trial's markers of that body onto the model's
    virtual markers of the same names (placed on the body by OpenSim's marker placer when the
    model was scaled to this subject).

Methods
-------
hip, ``mb``: the Harrington et al. (2007) regression (default) or Bell et al. (1990); hip,
``sphere``: the least-squares sphere fit of the thigh cluster in the pelvis cluster frame (the
study's method); hip, ``score``: SCoRE (Ehrig et al. 2006). Knee, ``mb``: centre = midpoint of the
femoral epicondyle markers, axis = the transepicondylar line (the study's MB knee); knee,
``helical``: the mean instantaneous helical axis of the shank in the thigh frame over the frames
with knee flexion <= ``knee_max_flexion_deg`` (the loaded, stance-phase range the study chose)
and angular speed > 10 % of its maximum, the centre where that axis crosses the mid-plane between
the epicondyles (the study's FC knee); knee, ``sara``: SARA (Ehrig et al. 2007) over the same
frames, centre likewise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, filtfilt

from kneepipe.errors import InputError
from kneepipe.functional import (
    angle_between_axes_deg,
    axis_point_in_plane,
    instantaneous_helical_axes,
    mean_helical_axis,
    relative_poses,
    rigid_transforms_from_markers,
    sara_axis,
    score_centre,
    sphere_centre_from_trajectories,
)
from kneepipe.io.trc import MarkerTrial

FloatArray = NDArray[np.float64]

HIP_REGRESSIONS = ("harrington", "bell")
HIP_FC_METHODS = ("sphere", "score")
KNEE_FC_METHODS = ("helical", "sara")


@dataclass(frozen=True)
class MarkerNames:
    """Marker names of one side; ``{S}`` is replaced by the side prefix (R or L)."""

    r_asis: str = "R.ASIS"
    l_asis: str = "L.ASIS"
    sacrum: str = "V.Sacral"
    thigh: tuple[str, ...] = ("{S}.Thigh.Upper", "{S}.Thigh.Front", "{S}.Thigh.Rear")
    shank: tuple[str, ...] = ("{S}.Shank.Upper", "{S}.Shank.Front", "{S}.Shank.Rear")
    knee_lat: str = "{S}.Knee.Lat"
    knee_med: str = "{S}.Knee.Med"
    ankle_lat: str = "{S}.Ankle.Lat"
    ankle_med: str = "{S}.Ankle.Med"

    def side(self, prefix: str) -> dict[str, object]:
        """Names with ``{S}`` filled in for one side (prefix ``R`` or ``L``)."""

        def fill(v: object) -> object:
            if isinstance(v, tuple):
                return tuple(s.replace("{S}", prefix) for s in v)
            return str(v).replace("{S}", prefix)

        return {k: fill(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class ModelMarkers:
    """The model's virtual markers: name -> (body name, location in the body, m)."""

    locations: dict[str, tuple[str, FloatArray]]
    source: Path | None = None  #: the model file, named in errors

    def on_body(self, body: str, names: list[str]) -> tuple[list[str], FloatArray]:
        """The given names that sit on ``body`` and their (k, 3) locations (m)."""
        keep = [n for n in names if n in self.locations and self.locations[n][0] == body]
        return keep, np.array([self.locations[n][1] for n in keep]).reshape(-1, 3)


@dataclass
class SideCalibration:
    """Hip and knee of one side by every method, in cluster (static-lab, mm) and body (m) frames.

    Attributes
    ----------
    side : str
        ``r`` or ``l``.
    hip_lab_mm : dict
        method -> (3,) hip centre in static-lab coordinates (mm). Methods ``mb``, ``sphere``,
        ``score``; SCoRE's centre as seen from the thigh is ``hip_lab_thigh_mm['score']``.
    knee_centre_lab_mm, knee_axis_lab : dict
        method -> (3,) knee centre (mm) and unit axis (pointing to the subject's right) in
        static-lab coordinates; methods ``mb``, ``helical``, ``sara``.
    T_body_lab : dict
        body name -> 4x4 map from static-lab (mm) to the body frame (m) (rotation and
        translation; the mm -> m factor is applied before it).
    body_fit_rms_mm : dict
        body -> RMS of the static-lab -> model-marker fit (mm).
    diagnostics : dict
        Fit residuals, conditioning, frames used, knee flexion range, axis spread.
    """

    side: str
    hip_lab_mm: dict[str, FloatArray] = field(default_factory=dict)
    hip_lab_thigh_mm: dict[str, FloatArray] = field(default_factory=dict)
    knee_centre_lab_mm: dict[str, FloatArray] = field(default_factory=dict)
    knee_axis_lab: dict[str, FloatArray] = field(default_factory=dict)
    T_body_lab: dict[str, FloatArray] = field(default_factory=dict)
    body_fit_rms_mm: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, object] = field(default_factory=dict)

    @property
    def pelvis(self) -> str:
        return "pelvis"

    @property
    def femur(self) -> str:
        return f"femur_{self.side}"

    @property
    def tibia(self) -> str:
        return f"tibia_{self.side}"

    def point_in_body_m(self, body: str, point_lab_mm: FloatArray) -> FloatArray:
        """A static-lab point (mm) in a model body frame (m)."""
        T = self.T_body_lab[body]
        return T[:3, :3] @ (np.asarray(point_lab_mm) / 1000.0) + T[:3, 3]

    def vector_in_body(self, body: str, vector_lab: FloatArray) -> FloatArray:
        """A static-lab direction in a model body frame."""
        return self.T_body_lab[body][:3, :3] @ np.asarray(vector_lab)

    def hip_in_pelvis_m(self, method: str) -> FloatArray:
        return self.point_in_body_m(self.pelvis, self.hip_lab_mm[method])

    def hip_in_femur_m(self, method: str) -> FloatArray:
        lab = self.hip_lab_thigh_mm.get(method, self.hip_lab_mm[method])
        return self.point_in_body_m(self.femur, lab)

    def knee_centre_in_femur_m(self, method: str) -> FloatArray:
        return self.point_in_body_m(self.femur, self.knee_centre_lab_mm[method])

    def knee_axis_in_femur(self, method: str) -> FloatArray:
        return self.vector_in_body(self.femur, self.knee_axis_lab[method])

    def T_femur_tibia_static(self) -> FloatArray:
        """Pose of the tibia body in the femur body at the static trial (4x4, m)."""
        return self.T_body_lab[self.femur] @ np.linalg.inv(self.T_body_lab[self.tibia])


def lowpass_markers(points_mm: FloatArray, rate_hz: float, cutoff_hz: float) -> FloatArray:
    """Zero-lag second-order Butterworth low-pass of marker trajectories along time (axis 0),
    as the study filtered its calibration data (6 Hz; Pietersma 2014, section 2.3).

    Parameters
    ----------
    points_mm : (n_frames, ...) float
        Marker trajectories, time along axis 0 (mm).
    rate_hz : float
        Sampling rate (Hz).
    cutoff_hz : float
        Cut-off (Hz); outside (0, rate_hz / 2) the data are returned unfiltered.

    Returns
    -------
    (n_frames, ...) float
        Filtered trajectories (mm), same shape.
    """
    if cutoff_hz <= 0 or cutoff_hz >= rate_hz / 2:
        return np.asarray(points_mm, dtype=float)
    b, a = butter(2, cutoff_hz / (rate_hz / 2))
    return filtfilt(b, a, points_mm, axis=0)


def pelvis_frame(r_asis: FloatArray, l_asis: FloatArray, sacrum: FloatArray) -> FloatArray:
    """Anatomical pelvis frame (4x4, static-lab mm) from the ASIS and sacral markers.

    Origin at the ASIS midpoint; z = unit(RASIS - LASIS); x = the component of (ASIS midpoint -
    sacrum) perpendicular to z (anterior); y = z x x (superior).

    Parameters
    ----------
    r_asis, l_asis, sacrum : (3,) float
        Marker positions, static lab frame (mm).

    Returns
    -------
    (4, 4) float
        ``T_lab_pelvis``: pelvis anatomical frame -> lab (mm).
    """
    origin = 0.5 * (r_asis + l_asis)
    z = r_asis - l_asis
    z /= np.linalg.norm(z)
    x = origin - sacrum
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = origin
    return T


def hip_centre_regression(
    pelvic_width_mm: float,
    pelvic_depth_mm: float,
    leg_length_mm: float,
    side_sign: float,
    method: str,
) -> FloatArray:
    """Hip joint centre in the anatomical pelvis frame (mm) by a published regression.

    Parameters
    ----------
    pelvic_width_mm : float
        Distance between the ASIS markers.
    pelvic_depth_mm : float
        Antero-posterior distance between the ASIS midpoint and the PSIS midpoint (the sacral
        marker here).
    leg_length_mm : float
        ASIS to medial malleolus of that side (Harrington only).
    side_sign : float
        +1 right, -1 left.
    method : {'harrington', 'bell'}
        ``harrington``: Harrington et al. (2007) J Biomech 40:595-602, the equations with leg
        length: x = -0.24 PD - 9.9, y = -0.16 PW - 0.04 LL - 7.1, z = +/-(0.28 PD + 0.16 PW +
        7.9) mm. ``bell``: Bell, Pedersen & Brand (1990) J Biomech 23:617-621 as usually
        tabulated: x = -0.19 PW, y = -0.30 PW, z = +/-0.36 PW (the study's MB hip,
        Pietersma 2014, Appendix C1.1).

    Returns
    -------
    (3,) float
        The hip centre, anatomical pelvis frame (:func:`pelvis_frame`), mm.

    Raises
    ------
    ValueError
        ``method`` is not one of ``HIP_REGRESSIONS``.

    Notes
    -----
    Harrington is the default of kneepipe: against medical imaging it was the most accurate
    regression in adults (Sangeux et al. 2011, 2014) and better than functional calibration in
    children with cerebral palsy (Peters et al. 2012), the population the study is about
    (docs/gait.md gives the DOIs); Bell's percentages of the pelvic width come from 7 adult men.
    """
    if method == "harrington":
        return np.array(
            [
                -0.24 * pelvic_depth_mm - 9.9,
                -0.16 * pelvic_width_mm - 0.04 * leg_length_mm - 7.1,
                side_sign * (0.28 * pelvic_depth_mm + 0.16 * pelvic_width_mm + 7.9),
            ]
        )
    if method == "bell":
        return np.array(
            [-0.19 * pelvic_width_mm, -0.30 * pelvic_width_mm, side_sign * 0.36 * pelvic_width_mm]
        )
    raise ValueError(f"hip regression must be one of {HIP_REGRESSIONS}, got {method!r}")


def _finite_frames(trial: MarkerTrial, names: list[str]) -> NDArray[np.bool_]:
    pts = trial.markers(names)
    return np.all(np.isfinite(pts), axis=(1, 2))


def _body_map(
    static_mm: dict[str, FloatArray], model: ModelMarkers, body: str, names: list[str]
) -> tuple[FloatArray, float]:
    """Rigid map static-lab (mm) -> body (m) from the markers of ``names`` on ``body``."""
    keep, loc_m = model.on_body(body, [n for n in names if n in static_mm])
    if len(keep) < 3:
        raise InputError(
            model.source,
            f"the model has only {len(keep)} of the markers {names} on {body}",
            "use a model with at least 3 virtual markers per calibrated body",
            field=body,
        )
    ref_m = np.array([static_mm[n] for n in keep]) / 1000.0
    fit = rigid_transforms_from_markers(ref_m, loc_m[None])
    T = np.eye(4)
    T[:3, :3] = fit.R[0]
    T[:3, 3] = fit.t[0]
    return T, float(fit.rms[0] * 1000.0)


def calibrate_side(
    static: MarkerTrial,
    walk: MarkerTrial,
    model: ModelMarkers,
    side: str,
    *,
    names: MarkerNames | None = None,
    hip_regression: str = "harrington",
    cutoff_hz: float = 6.0,
    knee_max_flexion_deg: float = 40.0,
    min_speed_fraction: float = 0.1,
    stance: NDArray[np.bool_] | None = None,
) -> SideCalibration:
    """MB and FC hip and knee of one side from a static and a functional (here: walking) trial.

    Parameters
    ----------
    static : MarkerTrial
        Static standing trial with the ASIS, sacral, cluster, epicondyle and malleolus markers.
    walk : MarkerTrial
        The functional trial (the walking trial: no separate functional trial exists for this
        subject), with the pelvis, thigh and shank clusters.
    model : ModelMarkers
        The OpenSim model's virtual markers (body and location, m).
    side : {'r', 'l'}
    names : MarkerNames, optional
    hip_regression : {'harrington', 'bell'}
    cutoff_hz : float
        Low-pass cut-off of the walking markers before the functional fits (0: none).
    knee_max_flexion_deg : float
        Frames used for the knee axis: shank-in-thigh rotation from the static pose at most this.
    min_speed_fraction : float
        IHA samples kept above this fraction of the peak angular speed (the study: 10 %).
    stance : (n,) bool, optional
        Per walking frame, whether this side's foot is loaded (from the ground reaction
        forces): the FC knee then uses loaded frames only, the study's loaded knee flexion.
        Default: every frame within ``knee_max_flexion_deg``.

    Returns
    -------
    SideCalibration
    """
    if side not in ("r", "l"):
        raise ValueError(f"side must be 'r' or 'l', got {side!r}")
    names = names or MarkerNames()
    n = names.side(side.upper())
    sign = 1.0 if side == "r" else -1.0
    pelvis = [n["r_asis"], n["l_asis"], n["sacrum"]]
    thigh = list(n["thigh"])
    shank = list(n["shank"])
    needed_static = [*pelvis, *thigh, *shank, n["knee_lat"], n["knee_med"], n["ankle_med"]]
    st = {name: static.mean_position(name) for name in needed_static}
    for extra in (n["ankle_lat"],):
        if extra in static.names:
            st[extra] = static.mean_position(extra)
    cal = SideCalibration(side=side)

    # --- model body frames -------------------------------------------------------------------
    for body, body_names in (
        ("pelvis", pelvis),
        (cal.femur, [*thigh, n["knee_lat"], n["knee_med"]]),
        (cal.tibia, [*shank, n["ankle_lat"], n["ankle_med"]]),
    ):
        cal.T_body_lab[body], cal.body_fit_rms_mm[body] = _body_map(st, model, body, body_names)

    # --- marker-based hip and knee -----------------------------------------------------------
    T_pa = pelvis_frame(st[n["r_asis"]], st[n["l_asis"]], st[n["sacrum"]])
    pw = float(np.linalg.norm(st[n["r_asis"]] - st[n["l_asis"]]))
    pd = float(abs((T_pa[:3, 3] - st[n["sacrum"]]) @ T_pa[:3, 0]))
    asis = st[n["r_asis"] if side == "r" else n["l_asis"]]
    ll = float(np.linalg.norm(asis - st[n["ankle_med"]]))
    hjc_pa = hip_centre_regression(pw, pd, ll, sign, hip_regression)
    cal.hip_lab_mm["mb"] = T_pa[:3, :3] @ hjc_pa + T_pa[:3, 3]
    lat, med = st[n["knee_lat"]], st[n["knee_med"]]
    axis_mb = lat - med if side == "r" else med - lat  # to the subject's right
    axis_mb /= np.linalg.norm(axis_mb)
    cal.knee_centre_lab_mm["mb"] = 0.5 * (lat + med)
    cal.knee_axis_lab["mb"] = axis_mb
    cal.diagnostics.update(
        pelvic_width_mm=pw, pelvic_depth_mm=pd, leg_length_mm=ll, hip_regression=hip_regression
    )

    # --- functional: cluster poses over the walking trial ------------------------------------
    ok = _finite_frames(walk, [*pelvis, *thigh, *shank])
    if ok.sum() < 20:
        raise InputError(
            walk.path,
            f"only {int(ok.sum())} frames see every pelvis, thigh and shank marker of side {side}",
            "fill the gaps or use a longer trial",
        )
    pts = lowpass_markers(walk.points_mm[ok], walk.rate_hz, cutoff_hz)
    idx = {name: i for i, name in enumerate(walk.names)}

    def cluster(names_: list[str]):
        ref = np.array([st[m] for m in names_])
        return rigid_transforms_from_markers(ref, pts[:, [idx[m] for m in names_]])

    P, T, S = cluster(pelvis), cluster(thigh), cluster(shank)
    cal.diagnostics["cluster_rms_mm"] = {
        "pelvis": float(P.rms.mean()),
        "thigh": float(T.rms.mean()),
        "shank": float(S.rms.mean()),
    }
    cal.diagnostics["frames"] = int(ok.sum())

    # hip: thigh markers in the pelvis cluster frame -> sphere; paired poses -> SCoRE
    Rpt = np.swapaxes(P.R, 1, 2)
    thigh_in_pelvis = np.einsum("nij,nmj->nmi", Rpt, pts[:, [idx[m] for m in thigh]] - P.t[:, None])
    sph = sphere_centre_from_trajectories(thigh_in_pelvis)
    cal.hip_lab_mm["sphere"] = sph.centre
    sc = score_centre(P.R, P.t, T.R, T.t)
    cal.hip_lab_mm["score"] = sc.centre
    cal.hip_lab_thigh_mm["score"] = sc.centre_distal
    R_pt, _ = relative_poses(P.R, P.t, T.R, T.t)
    cal.diagnostics["hip"] = {
        "sphere_rms_mm": sph.rms,
        "sphere_sd_mm": sph.sd.tolist(),
        "sphere_condition": sph.condition,
        "score_rms_mm": sc.rms,
        "score_sd_mm": sc.sd.tolist(),
        "hip_rotation_range_deg": float(np.degrees(_rotation_angles(R_pt).max())),
    }

    # knee: shank in thigh
    R_ts, t_ts = relative_poses(T.R, T.t, S.R, S.t)
    flex_deg = np.degrees(_rotation_angles(R_ts))
    ih = instantaneous_helical_axes(R_ts, t_ts, 1.0 / walk.rate_hz)
    loaded = flex_deg <= knee_max_flexion_deg
    if stance is not None:
        stance = np.asarray(stance, dtype=bool)
        if stance.shape != (len(walk.time_s),):
            raise ValueError(f"stance must have one value per walking frame, got {stance.shape}")
        loaded &= stance[ok]
    if loaded.sum() < 10:
        raise InputError(
            walk.path,
            f"only {int(loaded.sum())} frames with knee rotation <= {knee_max_flexion_deg} deg",
            "raise gait.knee_max_flexion_deg, check the shank cluster names or the GRF set-up",
        )
    fast = ih.angle > min_speed_fraction * ih.angle[loaded].max()
    use = loaded & fast & np.all(np.isfinite(ih.point), axis=1)
    mid = cal.knee_centre_lab_mm["mb"]
    mean_ax = mean_helical_axis(ih.direction[use], ih.point[use])
    ax = mean_ax.direction * np.sign(mean_ax.direction @ axis_mb)
    cal.knee_axis_lab["helical"] = ax
    cal.knee_centre_lab_mm["helical"] = axis_point_in_plane(mean_ax.point, ax, mid, axis_mb)
    sara = sara_axis(T.R[loaded], T.t[loaded], S.R[loaded], S.t[loaded])
    ax_s = sara.direction * np.sign(sara.direction @ axis_mb)
    cal.knee_axis_lab["sara"] = ax_s
    cal.knee_centre_lab_mm["sara"] = axis_point_in_plane(sara.point, ax_s, mid, axis_mb)
    # the IHA's crossing of the mid-plane over the loaded frames: the study's "knee translation"
    crossings = np.array(
        [
            axis_point_in_plane(p, d, mid, axis_mb)
            for p, d in zip(ih.point[use], ih.direction[use], strict=True)
            if abs(d @ axis_mb) > 0.5
        ]
    )
    cal.diagnostics["knee"] = {
        "flexion_range_deg": [float(flex_deg.min()), float(flex_deg.max())],
        "frames_loaded": int(loaded.sum()),
        "stance_from_grf": stance is not None,
        "iha_samples": int(use.sum()),
        "iha_spread_deg": mean_ax.spread_deg,
        "iha_rms_mm": mean_ax.rms,
        "sara_rms_mm": sara.rms,
        "sara_conditioning": sara.conditioning,
        "axis_angle_helical_vs_mb_deg": angle_between_axes_deg(ax, axis_mb),
        "axis_angle_sara_vs_mb_deg": angle_between_axes_deg(ax_s, axis_mb),
        "iha_crossing_range_mm": (np.ptp(crossings, axis=0).tolist() if len(crossings) else []),
    }
    return cal


def _rotation_angles(R: FloatArray) -> FloatArray:
    """Rotation angle (rad) of each (n, 3, 3) rotation."""
    return np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
