"""Settings of the MuJoCo tracing engine: physics step, servo gains, grip, tactile camera, rods.

Units in every name. The defaults are the engine's calibration on the bundled YuMi model
(see ``docs/simulator-mujoco.md``); the geometry (``p_0``, start poses, cameras, pad) comes
from :class:`~vitac.runtime.sim.sim_config.SimConfig`, shared with the geometric engine.
"""
from __future__ import annotations

from pydantic import Field

from vitac.runtime.config import ConfigModel

__all__ = ["MujocoConfig", "RodPhysics", "ROD_PHYSICS", "MUJOCO_EXTRA_HINT"]

#: What to install when ``mujoco`` is missing.
MUJOCO_EXTRA_HINT = "the MuJoCo engine needs the 'sim' extra: pip install vitac-tracing[sim]"


class RodPhysics(ConfigModel):
    """Elastic-rod parameters of one 1D preset (a chain of capsules on ball joints, :mod:`.objects`).

    The bending stiffness of the discrete rod is ``k = E I / ds`` per joint [N m/rad] with
    ``I = pi r^4 / 4`` (the ball joint's spring acts on bending and twist alike: a rod with
    Poisson ratio ~0 twists as stiffly as it bends). Every joint gets armature
    ``k / omega_max^2`` so the stiffest bending mode stays at ``omega_max``
    (``omega_max dt`` = 0.15 at the 1 ms step: the spring is integrated explicitly) and
    damping ``2 zeta k / omega_max`` (critical at ``zeta`` = 1; MuJoCo integrates joint
    damping implicitly).

    Attributes:
        segments: rod segments (bodies) [-].
        young_pa: Young's modulus of the rod's bending [Pa].
        bending_mode_rad_s: ``omega_max``, the highest bending frequency kept [rad/s].
        damping_ratio: ``zeta`` of that mode [-].
    """

    segments: int = Field(40, ge=8, le=200)
    young_pa: float = Field(4.0e6, gt=0.0, le=1.0e9)
    bending_mode_rad_s: float = Field(150.0, gt=0.0, le=1000.0)
    damping_ratio: float = Field(1.0, ge=0.0, le=10.0)


#: Preset name -> rod physics. ``E`` of real cords: a 4 mm braided cable bends with EI ~1e-5 to
#: 1e-4 N m^2 (E = 1e6-1e7 Pa at r = 2 mm); the cable's 4e6 Pa gives EI = 5.0e-5 N m^2, the
#: flat 1.5 mm shoelace's 2e7 Pa 5.0e-6 N m^2 and the unseen 6 mm rope's 3e6 Pa 1.9e-4 N m^2
#: (the stiffest). A rod below ~1e-5 N m^2 is lost by the pinch whatever the expert does
#: (docs/simulator-mujoco.md: the neutral pivot of a sliding pinch).
ROD_PHYSICS: dict[str, RodPhysics] = {
    "shoelace": RodPhysics(young_pa=2.0e7),
    "cable": RodPhysics(young_pa=4.0e6),
    "rope": RodPhysics(young_pa=3.0e6),
}


class MujocoConfig(ConfigModel):
    """The MuJoCo engine's own settings.

    Attributes:
        timestep_s: physics step [s]; a servo period (4 ms) is ``round(period / timestep)``
            steps (Euler integrator: flex elasticity is explicit in MuJoCo 4).
        joint_kp_nm_rad: position gain of each arm joint's servo [N m/rad].
        joint_kv_nms_rad: velocity gain (with the commanded velocity as feed-forward)
            [N m s/rad]: torque ``kp (q_cmd - q) + kv (dq_cmd - dq)``.
        joint_armature_kgm2: reflected motor inertia added to every arm joint [kg m^2].
        link_density_kg_m3: density of the link capsules (their mass and inertia) [kg/m^3];
            the arms are gravity-compensated (as the ABB controller is).
        grip_force_n: closing force of each finger pad when it squeezes [N] (~3 N per pad,
            the feasibility study's grip that kept the cable).
        open_force_n: largest opening force of a finger [N].
        finger_kp_n_m: finger position gain before the force saturation [N/m].
        finger_kv_ns_m: finger velocity gain [N s/m].
        finger_speed_m_s: speed of each finger's ramped target [m/s] (opening speed / 2).
        pad_half_size_m: finger pad box half extents ``(normal, along u, along v)`` [m].
        pad_friction: finger pad friction (MuJoCo takes the larger of the pair) [-].
        tactile_camera_behind_m: the pad's depth camera sits this far behind the gel
            surface, inside the finger [m] (the optics' ``gel_surface_distance_m``).
        gel_indentation_m: the finger box is rigid; the gel's compliance is modelled by
            reading object surfaces up to this far in front of the pad face as pressed into
            the gel (a 2 mm radius rod touching the face shows a ``2 sqrt(2 r h - h^2)``
            = 3.2 mm wide imprint at 0.8 mm, the cable preset's imprint width) [m].
        hold_grace_s: the right gripper still counts as holding this long after its last
            pad contact with the object [s].
        pinch_distance_m: the object counts as in the pinch while its centre line lies within
            half the opening plus its radius plus this of the pad frame's plane [m].
        settle_s: physics time run at reset with the robot at rest so the object settles [s].
        solref_timeconst_s: contact solver time constant [s] (MuJoCo ``solref[0]``).
        pinch_solimp: MuJoCo ``solimp`` of the pad and rod contacts. MuJoCo's soft contacts
            are normalised by the effective mass: the penetration that carries a force ``F``
            is ``x = F A (1 - d) / (d k)`` (``A`` ~ 1 / vertex mass, ``k ~ 1 / tc^2``), 11 mm
            for 3 N on a 0.2 g cable vertex at the default ``d = 0.95``; ``d = 0.9999`` (the
            most MuJoCo allows) makes it ~0.02 mm, so the pads pinch the rod instead of
            passing through it.
        table_friction: table Coulomb friction (MuJoCo takes the larger of a pair's, so the
            rod slides on the table with this and in the fingers with its preset's) [-].
        tactile_texture: press the preset's texture into the tactile image, moving with the
            material (:mod:`~vitac.runtime.sim.mujoco.tactile_surface`); False: the optics'
            relief fixed on the pad, the same for every object (sessions 5-11).
        texture_relief_per_contrast_m: the texture's relief standard deviation per unit of
            the preset's ``texture_contrast`` [m] (0.1 mm: 20-40 um on the presets).
        tactile_shear: move the tactile markers with the gel's shear under the friction
            force on the pad; False: markers at rest.
        gel_shear_modulus_pa: the elastomer's shear modulus ``G`` [Pa] (GelSight gels are
            silicones of Shore 00-10 to 00-30, Young's modulus 0.1-0.3 MPa, ``G ~ E / 3``).
        max_gel_shear_m: the largest displacement of the gel surface [m] (the gel slips on
            the object beyond it).
    """

    timestep_s: float = Field(0.001, gt=1e-4, le=0.004)
    joint_kp_nm_rad: float = Field(4000.0, gt=0.0)
    joint_kv_nms_rad: float = Field(120.0, ge=0.0)
    joint_armature_kgm2: float = Field(0.5, ge=0.0)
    link_density_kg_m3: float = Field(800.0, gt=0.0)
    grip_force_n: float = Field(3.0, gt=0.0, le=50.0)
    open_force_n: float = Field(10.0, gt=0.0, le=100.0)
    finger_kp_n_m: float = Field(5000.0, gt=0.0)
    finger_kv_ns_m: float = Field(20.0, ge=0.0)
    finger_speed_m_s: float = Field(0.025, gt=0.0, le=1.0)
    pad_half_size_m: tuple[float, float, float] = (0.004, 0.0125, 0.0135)
    pad_friction: float = Field(0.1, gt=0.0, le=2.0)
    tactile_camera_behind_m: float = Field(0.006, gt=0.003, le=0.02)
    gel_indentation_m: float = Field(0.0008, ge=0.0, le=0.0015)
    hold_grace_s: float = Field(0.15, ge=0.0, le=2.0)
    pinch_distance_m: float = Field(0.002, ge=0.0, le=0.02)
    settle_s: float = Field(0.3, ge=0.0, le=5.0)
    solref_timeconst_s: float = Field(0.002, gt=0.0, le=0.1)
    pinch_solimp: tuple[float, float, float, float, float] = (0.9999, 0.9999, 0.001, 0.5, 2.0)
    table_friction: float = Field(0.6, gt=0.0, le=2.0)
    tactile_texture: bool = True
    texture_relief_per_contrast_m: float = Field(1.0e-4, ge=0.0, le=1.0e-3)
    tactile_shear: bool = True
    gel_shear_modulus_pa: float = Field(5.0e4, gt=1.0e3, le=1.0e7)
    max_gel_shear_m: float = Field(0.001, ge=0.0, le=0.005)
