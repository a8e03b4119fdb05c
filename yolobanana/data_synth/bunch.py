"""The banana bunch and its stalk: peduncle, rachis, helically arranged hands of curved fingers, male bud.

Physical truth comes from this geometry, never from a regression (SPEC §4.5):

- ``weight_kg = finger_density * sum(finger volumes) + rachis_density * rachis volume``, where each
  finger's volume is the exact volume of its closed, watertight tube mesh (divergence theorem), and the
  rachis volume is that of the rachis tube between the top hand and the bottom hand (the part a grower
  cuts and weighs, seed 002 §3.3). The male bud and the bare rachis below the last hand are not weighed.
- Documented ranges (Cavendish type, harvest stage): 6–12 hands of 12–22 fingers (the top hand's
  count: lower hands taper to 0.75× it at the bottom, at least 6, as on real bunches); finger length
  150–250 mm (along its curved axis), diameter 30–45 mm; finger density 0.95–1.00 g/cm³; stalk
  (peduncle) diameter 50–90 mm; rachis density 0.90–1.00 g/cm³; bunch height 0.6–1.4 m. The size
  traits share one latent vigour (:meth:`BunchParams.sample`), so a bunch's envelope predicts its weight
  about as well as on real bunches.

Geometry: the bunch hangs along a unit ``axis`` (mostly straight down). Hand ``i`` sits at
``i * spacing`` below the top, centred on azimuth ``phi0 + i * 137.5°`` (a helix), its fingers in two
rows on an arc of 150–230°; each finger leaves the rachis outward and slightly down, then curves up (the
negative geotropism of banana fingers).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mesh import Mesh, _normalize, batch, merge, signed_volumes, tubes
from .plant import srgb

FINGER_RING = 10  # vertices around a finger (with 5 ridges)
FINGER_SAMPLES = 9  # rings along a finger

# Scatter of each size trait about the bunch's latent vigour (fraction of its range, normal σ). Real
# bunches follow an allometry: a bunch's height, hands, finger length and girth grow together, so that
# height and a volume-like term explain most of its weight (seed 002 Table 3: R² 0.89 for h + Vp on
# weighed bunches). With independent draws that share was 0.40 on the true h and w of 150 bunches; with
# 0.2 it is 0.84 (h, w²h; one-off check of this change, seed 0), a little under the seed's figure, which
# was measured with its own errors.
VIGOUR_SPREAD = 0.2


@dataclass
class BunchParams:
    """Sampled bunch parameters (mm, g/cm³)."""

    n_hands: int
    fingers_per_hand: int
    finger_length: float
    finger_diameter: float
    spacing: float
    rachis_diameter: float
    finger_density: float
    rachis_density: float
    male_bud: bool
    curvature: float
    colour: tuple = (120.0, 150.0, 45.0)

    @classmethod
    def sample(cls, rng, dense: float | None = None) -> BunchParams:
        """Draw a bunch with the size allometry of real bunches (:data:`VIGOUR_SPREAD`).

        One latent *vigour* ``v ~ U(0, 1)`` (how well the plant filled its bunch) sets the bunch height
        (0.6–1.4 m), the finger length (150–250 mm), the finger diameter (30–45 mm) and half of the
        fingers per hand (12–22; the other half is ``dense``, 0–1, compact vs sparse), each as
        ``clip(v + N(0, VIGOUR_SPREAD), 0, 1)`` mapped onto its range; the hand count grows with the
        height (6–12) and the hand spacing fills it. The ranges are those of the module docstring (each
        trait piles up a little at its range ends, from the clip); big bunches have big fingers.
        """
        dense = rng.random() if dense is None else dense  # 1 = compact, 0 = sparse
        vigour = rng.random()

        def share() -> float:  # a trait that follows the vigour, with its own scatter, in [0, 1]
            return float(np.clip(vigour + rng.normal(0.0, VIGOUR_SPREAD), 0.0, 1.0))

        height = 600 + 800 * share()
        n_hands = int(np.clip(round(6 + (height - 600) / 800 * 6 + rng.normal(0, 1.0)), 6, 12))
        length = 150 + 100 * share()
        spacing = float(np.clip((height - 0.6 * length) / (n_hands - 1.0), 50, 150))
        fingers = int(np.clip(round(12 + 10 * (0.5 * share() + 0.5 * dense)), 12, 22))
        return cls(
            n_hands=n_hands,
            fingers_per_hand=fingers,
            finger_length=float(length),
            finger_diameter=30 + 15 * share(),
            spacing=spacing,
            rachis_diameter=float(rng.uniform(50, 90)),
            finger_density=float(rng.uniform(0.95, 1.00)),
            rachis_density=float(rng.uniform(0.90, 1.00)),
            male_bud=bool(rng.random() < 0.5),
            curvature=float(rng.uniform(0.6, 1.3)),
            colour=tuple(rng.uniform([95, 130, 30], [150, 175, 70]).tolist()),
        )


@dataclass
class Bunch:
    """A built bunch. Meshes in world mm; ``finger_volumes_mm3`` (n_fingers,); weights in kg."""

    params: BunchParams
    fingers: Mesh
    rachis: Mesh
    male: Mesh
    finger_volumes_mm3: np.ndarray
    rachis_volume_mm3: float
    n_fingers: int
    top: np.ndarray
    axis: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def weight_kg(self) -> float:
        """Physical weight: finger volumes × density + rachis volume × density (g/cm³ = 1e-6 kg/mm³)."""
        p = self.params
        return float(
            1e-6 * (p.finger_density * self.finger_volumes_mm3.sum() + p.rachis_density * self.rachis_volume_mm3)
        )

    @property
    def mesh(self) -> Mesh:
        """The weighed bunch (fingers + rachis), the object the bunch box and h/w describe."""
        return merge([self.fingers, self.rachis])


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``axis`` (and to each other)."""
    e1 = _normalize(np.cross(axis, [0.0, 1.0, 0.3]))
    return e1, np.cross(axis, e1)


def finger_profile(s: np.ndarray) -> np.ndarray:
    """Finger radius / nominal radius along the normalised arc ``s`` in [0, 1]: a short thin pedicel,
    a full body, a blunt tip."""
    neck = 0.35 + 0.65 * np.clip((s - 0.03) / 0.15, 0, 1) ** 0.6
    tip = np.sqrt(np.clip(1 - ((s - 0.85) / 0.15).clip(0) ** 2, 0.15, 1))
    return neck * tip


def build_bunch(rng, top, axis, params: BunchParams) -> Bunch:
    """Build fingers, rachis and male bud hanging from ``top`` (3,) mm along unit ``axis`` (3,)."""
    p = params
    top = np.asarray(top, dtype=np.float64)
    axis = _normalize(np.asarray(axis, dtype=np.float64))
    up = -axis
    e1, e2 = _frame(axis)
    r_rachis = 0.5 * p.rachis_diameter * 0.8
    phi0 = rng.uniform(0, 2 * np.pi)
    # --- per-finger parameters (all fingers at once)
    hand_idx, row_idx, az, scale = [], [], [], []
    for i in range(p.n_hands):
        taper = 1.0 - 0.2 * i / max(p.n_hands - 1, 1)  # lower hands: smaller, fewer fingers
        nf = max(6, int(round(p.fingers_per_hand * (1.0 - 0.25 * i / max(p.n_hands - 1, 1)))))
        n_outer = (nf + 1) // 2
        n_inner = nf - n_outer
        span = np.radians(rng.uniform(150, 230))
        centre = phi0 + i * np.radians(137.5) + rng.normal(0, 0.2)
        for row, m in ((0, n_outer), (1, n_inner)):
            a = centre + span * (np.linspace(-0.5, 0.5, m) if m > 1 else np.zeros(1))
            a = a + (0.5 * span / max(m, 1)) * row + rng.normal(0, 0.04, m)
            hand_idx += [i] * m
            row_idx += [row] * m
            az += a.tolist()
            scale += (taper * np.exp(rng.normal(0, 0.06, m))).tolist()
    hand_idx = np.array(hand_idx)
    row_idx = np.array(row_idx)
    az = np.array(az)
    scale = np.array(scale)
    k = len(az)
    length = p.finger_length * scale * (1.0 - 0.08 * row_idx)
    radius = 0.5 * p.finger_diameter * np.sqrt(scale) * (1.0 - 0.05 * row_idx)
    # --- centrelines: in the plane (radial, up), angle from the radial direction
    s = np.linspace(0.0, 1.0, FINGER_SAMPLES)
    radial = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2  # (k, 3)
    g0 = rng.uniform(-0.5, -0.1, k) + 0.25 * row_idx  # start pointing out and down
    g1 = g0 + p.curvature * rng.uniform(0.9, 1.4, k) + 0.3 * row_idx  # end curved up
    gam = g0[:, None] + (g1 - g0)[:, None] * s[None] ** 0.9
    lateral = rng.normal(0, 0.08, k)[:, None] * s[None]
    tang_dir = np.cross(up, radial)  # sideways, in the hand's arc
    d = (
        np.cos(gam)[..., None] * radial[:, None]
        + np.sin(gam)[..., None] * up[None, None]
        + lateral[..., None] * tang_dir[:, None]
    )
    d = _normalize(d)
    steps = 0.5 * (d[:, 1:] + d[:, :-1]) * (length[:, None, None] / (FINGER_SAMPLES - 1))
    cushion = r_rachis + 0.25 * radius + 12.0 * row_idx
    drop = 50.0 + hand_idx * p.spacing + 15.0 * row_idx  # the first hand sits 50 mm below the top
    base = top + drop[:, None] * axis + cushion[:, None] * radial  # (k, 3)
    centres = base[:, None] + np.concatenate([np.zeros((k, 1, 3)), np.cumsum(steps, axis=1)], axis=1)
    rr = radius[:, None] * finger_profile(s)[None]
    ref = tang_dir  # the curve bends in the (radial, up) plane: its normal is tang_dir
    fv, ft = tubes(centres, rr, rr * 0.95, ref=ref, n_around=FINGER_RING, caps=True, ridges=5, ridge_depth=0.05)
    volumes = signed_volumes(fv, ft)
    nvf = fv.shape[1]
    # finger colours: one green per bunch, per-finger variation, dark tips, pale necks
    base_col = srgb(*params.colour)
    fc = base_col[None] * np.exp(rng.normal(0, 0.07, (k, 1))) * np.exp(rng.normal(0, 0.03, (k, 3)))
    along = np.concatenate([np.repeat(s, FINGER_RING), [0.0, 1.0]])
    cols = np.broadcast_to(fc[:, None], (k, nvf, 3)).copy()
    tipmask = along > 0.93
    cols[:, tipmask] = srgb(55, 45, 30)
    neck = along < 0.12
    cols[:, neck] = cols[:, neck] * 0.8 + srgb(110, 120, 60) * 0.2
    cols *= np.exp(rng.normal(0, 0.03, cols.shape[:2]))[..., None]
    around = np.concatenate([np.tile(np.arange(FINGER_RING), FINGER_SAMPLES), [0, 0]])
    pattern = np.broadcast_to((around * 0.5 + 0.25).astype(np.float32), (k, nvf))
    fingers = Mesh(
        fv.reshape(-1, 3),
        batch(fv, ft),
        cols.reshape(-1, 3).astype(np.float32),
        pattern.reshape(-1).astype(np.float32),
    )
    # --- rachis between the top and the bottom hand (+ a margin at each end), weighed
    span_len = (p.n_hands - 1) * p.spacing + 110.0
    n_r = 12
    rs = np.linspace(-30.0, span_len - 30.0, n_r)
    rc = top + rs[:, None] * axis
    rv, rt = tubes(rc[None], np.full((1, n_r), r_rachis), ref=[e1], n_around=12, caps=True)
    rachis_volume = float(signed_volumes(rv, rt)[0])
    rcol = srgb(*rng.uniform([80, 95, 40], [110, 115, 60]))
    rachis = Mesh(
        rv[0],
        rt,
        np.broadcast_to(rcol, (rv.shape[1], 3)).astype(np.float32)
        * np.exp(rng.normal(0, 0.1, (rv.shape[1], 1))).astype(np.float32),
        np.zeros(rv.shape[1], np.float32),
    )
    # --- male part: bare rachis with bract scars, then the purple bud
    male = Mesh.empty()
    if p.male_bud:
        bare = rng.uniform(150, 500)
        m_s = np.linspace(span_len - 30.0, span_len + bare, 8)
        sway = rng.normal(0, 0.08) * (m_s - m_s[0])[:, None] * e1[None]
        mc = top + m_s[:, None] * axis + sway
        mr = np.full((1, 8), r_rachis * 0.55)
        mv, mt = tubes(mc[None], mr, ref=[e1], n_around=8, caps=True)
        bud_len = rng.uniform(200, 320)
        bud_r = rng.uniform(55, 80)
        bs = np.linspace(0, 1, 12)
        bprof = bud_r * np.clip(np.sin(np.pi * np.clip(bs, 0, 1) ** 0.6), 0.08, 1)
        bc = mc[-1] + (bs * bud_len)[:, None] * _normalize(axis + sway[-1] / max(bare, 1))
        bv, bt = tubes(bc[None], bprof[None], ref=[e1], n_around=12, caps=True)
        scar = srgb(85, 70, 45)
        bud_col = srgb(*rng.uniform([95, 25, 40], [130, 45, 60]))
        male = merge(
            [
                Mesh(
                    mv[0],
                    mt,
                    np.broadcast_to(scar, (mv.shape[1], 3)).astype(np.float32),
                    np.zeros(mv.shape[1], np.float32),
                ),
                Mesh(
                    bv[0],
                    bt,
                    (bud_col[None] * np.exp(rng.normal(0, 0.1, (bv.shape[1], 1)))).astype(np.float32),
                    np.concatenate([np.tile(np.arange(12, dtype=np.float32), 12), [0, 0]]) * 0.5,
                ),
            ]
        )
    return Bunch(p, fingers, rachis, male, volumes, rachis_volume, k, top, axis)


STALK_LABEL_LENGTH = 400.0  # mm of peduncle above the bunch top that form the labelled "stalk"


@dataclass
class Stalk:
    """The peduncle. ``mesh``: its lowest :data:`STALK_LABEL_LENGTH` mm (arc length) above the bunch
    top, the labelled stalk (where a cutter works, and what a stalk box frames); ``upper``: the rest up
    to the crown (unlabelled, mostly among the leaves); ``centreline`` (S, 3) mm of the labelled part,
    from its top end down to the bunch top; ``radius`` mm."""

    mesh: Mesh
    upper: Mesh
    centreline: np.ndarray
    radius: float


def _stalk_tube(rng, c: np.ndarray, r: float, col: np.ndarray) -> Mesh:
    v, tri = tubes(c[None], np.full((1, len(c)), r), ref=[[1.0, 0.2, 0.1]], n_around=12, caps=True)
    nv = v.shape[1]
    cols = col[None] * np.exp(rng.normal(0, 0.1, (nv, 1)))
    brown = rng.random(nv) < 0.2
    cols[brown] = cols[brown] * 0.6 + srgb(90, 70, 45) * 0.4
    pattern = np.concatenate([np.tile(np.arange(12, dtype=np.float32) * 0.7, len(c)), [0, 0]])
    return Mesh(v[0], tri, cols.astype(np.float32), pattern.astype(np.float32))


def build_stalk(rng, crown, bunch_top, outward: np.ndarray, diameter: float) -> Stalk:
    """Peduncle from ``crown`` arcing out along ``outward`` (unit horizontal) and down to ``bunch_top``
    (a cubic Bézier); ``diameter`` mm."""
    crown = np.asarray(crown, dtype=np.float64)
    bunch_top = np.asarray(bunch_top, dtype=np.float64)
    drop = crown[2] - bunch_top[2]
    p1 = crown + outward * rng.uniform(0.2, 0.4) * drop + [0, 0, rng.uniform(0.15, 0.35) * drop]
    p2 = bunch_top + [0, 0, rng.uniform(0.4, 0.7) * drop]
    t = np.linspace(0, 1, 400)[:, None]
    c = ((1 - t) ** 3) * crown + 3 * ((1 - t) ** 2) * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * bunch_top
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    split = max(arc[-1] - STALK_LABEL_LENGTH, 0.25 * arc[-1])
    lower_s = np.linspace(split, arc[-1], 14)
    upper_s = np.linspace(0.0, split, 14)
    lower = np.stack([np.interp(lower_s, arc, c[:, k]) for k in range(3)], -1)
    upper = np.stack([np.interp(upper_s, arc, c[:, k]) for k in range(3)], -1)
    r = 0.5 * diameter
    col = srgb(*rng.uniform([85, 95, 45], [120, 120, 65]))  # green-brown
    return Stalk(_stalk_tube(rng, lower, r, col), _stalk_tube(rng, upper, r * 1.02, col), lower, r)
