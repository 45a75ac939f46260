# Copyright 2026 The dcnlp_planner Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.


"""The arm as MuJoCo MJCF and as URDF, both generated from :class:`ArmParameters`.

The chain is the planner's (core/model.py), written in each format's own terms:

* ``link1`` turns about z of ``base_link`` at the origin and lies along its own x.
* ``link2`` hangs at link 1's distal end. Its frame is turned by -pi/2 about z, so that its x
  (the link's rest direction) is -y of link 1, and it turns about its own y, which is link 1's
  axis. ``link3`` is the same about the same axis, at link 2's distal end.
* ``end_effector`` is a fixed frame at link 3's distal end (MJCF: a site).

Each link is a slim uniform rod: its mass at mid-length, inertia ``m L^2 / 12`` about the two
axes normal to it and none about its own. MuJoCo refuses a zero principal inertia, so the
MJCF gives the rod's own axis ``ROD_AXIS_INERTIA``, which no joint's motion can excite except
joint 1 through a vertical link, where it adds at most that much to ``D[0, 0]``.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from dcnlp_planner.core.model import ArmParameters, STANDARD_GRAVITY_M_S2
from dcnlp_planner.core.stop import LINK_RADIUS_M

JOINT_NAMES = ("joint1", "joint2", "joint3")
LINK_NAMES = ("link1", "link2", "link3")
#: Principal inertia (kg m^2) about a rod's own axis in MJCF: MuJoCo needs it > 0.
ROD_AXIS_INERTIA = 1e-9
#: MuJoCo's step (s): 1 kHz, as a real effort loop; RK4 keeps the arm's integration error
#: far below the catch radius.
TIMESTEP_S = 0.001


def _rod(length: float, mass: float) -> tuple[float, float]:
    """(centre of mass along the link (m), inertia normal to it about the centre (kg m^2))."""
    return length / 2.0, mass * length ** 2 / 12.0


#: How much shorter than link 3 its collision capsule is (m): a ball held at the end
#: effector (centre within the capture radius, radius up to 4 cm) touches only the catcher.
CATCHER_LENGTH_M = 0.1
#: Collision groups: a link collides with the ball and the spheres, never with a link.
_LINK, _BALL, _SPHERE = ('contype="2" conaffinity="0"', 'contype="1" conaffinity="2"',
                         'contype="1" conaffinity="3"')


def mjcf(params: ArmParameters | None = None, gravity_m_s2: float = STANDARD_GRAVITY_M_S2,
         timestep_s: float = TIMESTEP_S, ball: tuple[float, float] | None = None,
         spheres=()) -> str:
    """Return the MJCF model of the arm: three hinges with unlimited torque motors.

    No damping, no armature: the cell runs exactly the rigid-body dynamics the planner
    assumes, in another engine. Without ``ball`` there are no contacts and the ball is a
    marker (mocap). With ``ball`` = (radius m, mass kg) the ball is a free body with
    contacts: the links bat it away, the ``spheres`` ((centre, radius) pairs, m) are static
    geoms that the links and the ball hit, and the ``grip`` weld between link 3 and the
    ball, off at first, is the catcher's gripper (the cell switches it on at a capture).
    """
    p = params or ArmParameters()
    if p.inertia_convention != "physical":
        raise ValueError("MuJoCo models physical rods only (inertia_convention='physical')")
    (l1, l2, l3), (m1, m2, m3) = p.link_lengths_m, p.link_masses_kg

    physical = ball is not None

    def body(name, pos, quat, axis, length, mass, inner):
        com, inertia = _rod(length, mass)
        reach = length - CATCHER_LENGTH_M if physical and name == "link3" else length
        groups = _LINK if physical else 'contype="0" conaffinity="0"'
        return (
            f'<body name="{name}" pos="{pos}" quat="{quat}">'
            f'<joint name="{JOINT_NAMES[LINK_NAMES.index(name)]}" type="hinge" axis="{axis}"/>'
            f'<inertial pos="{com!r} 0 0" mass="{mass!r}" '
            f'diaginertia="{ROD_AXIS_INERTIA!r} {inertia!r} {inertia!r}"/>'
            f'<geom type="capsule" fromto="0 0 0 {reach!r} 0 0" size="{LINK_RADIUS_M!r}" '
            f'mass="0" '
            f'{groups} rgba="0.3 0.5 0.8 1"/>'
            f'{inner}</body>')

    # Rz(-pi/2) as a unit quaternion (w, x, y, z).
    turn = "0.7071067811865476 0 0 -0.7071067811865476"
    tip = f'<site name="end_effector" pos="{l3!r} 0 0" size="0.02"/>'
    link3 = body("link3", f"{l2!r} 0 0", "1 0 0 0", "0 1 0", l3, m3, tip)
    link2 = body("link2", f"{l1!r} 0 0", turn, "0 1 0", l2, m2, link3)
    link1 = body("link1", "0 0 0", "1 0 0 0", "0 0 1", l1, m1, link2)
    motors = "".join(f'<motor name="{j}" joint="{j}" gear="1" ctrllimited="false"/>'
                     for j in JOINT_NAMES)
    option = (f'<option timestep="{timestep_s!r}" gravity="0 0 {-gravity_m_s2!r}" '
              'integrator="RK4">')
    if not physical:
        return (
            '<mujoco model="dcnlp_arm">'
            f'{option}<flag contact="disable"/></option>'
            '<compiler angle="radian" autolimits="true"/>'
            f'<worldbody>{link1}'
            '<body name="ball" mocap="true"><geom type="sphere" size="0.03" contype="0" '
            'conaffinity="0" rgba="0.9 0.4 0.1 1"/></body>'
            f'</worldbody><actuator>{motors}</actuator></mujoco>')
    radius, mass = ball
    # A hollow ball's inertia (2/3 m r^2), as a tennis ball's nearly is.
    inertia = 2.0 / 3.0 * mass * radius ** 2
    obstacles = "".join(
        f'<geom name="sphere{k}" type="sphere" pos="{c[0]!r} {c[1]!r} {c[2]!r}" '
        f'size="{r!r}" {_SPHERE} rgba="0.8 0.2 0.2 0.4"/>' for k, (c, r) in enumerate(spheres))
    return (
        '<mujoco model="dcnlp_cell">'
        f'{option}</option>'
        '<compiler angle="radian" autolimits="true"/>'
        f'<worldbody>{link1}{obstacles}'
        f'<body name="ball" pos="0 0 10"><freejoint name="ball"/>'
        f'<inertial pos="0 0 0" mass="{mass!r}" diaginertia="{inertia!r} {inertia!r} '
        f'{inertia!r}"/><geom type="sphere" size="{radius!r}" mass="0" {_BALL} '
        'rgba="0.9 0.8 0.1 1"/></body></worldbody>'
        # A gripper's compliance: it takes the ball's last relative speed over some 50 ms,
        # not in the 2 ms of MuJoCo's stiff default (11-15 N for 0.4 m/s, measured).
        '<equality><weld name="grip" body1="link3" body2="ball" active="false" '
        'solref="0.05 1"/></equality>'
        f'<actuator>{motors}</actuator></mujoco>')


def urdf(params: ArmParameters | None = None) -> str:
    """Return the URDF of the arm, for robot_state_publisher, RViz and Foxglove.

    Joint limits are not the planner's business (it has none); URDF needs them on revolute
    joints, so the joints are ``continuous``. Effort and velocity are not limited either.
    """
    p = params or ArmParameters()
    (l1, l2, l3), masses = p.link_lengths_m, p.link_masses_kg
    lengths = (l1, l2, l3)
    out = ['<?xml version="1.0"?>',
           "<!-- Generated by dcnlp_planner.sim.descriptions.urdf from ArmParameters"
           f" {p.link_lengths_m} m, {p.link_masses_kg} kg. Regenerate with"
           " `dcnlp urdf > urdf/dcnlp_arm.urdf`; test/test_sim.py checks it. -->",
           f'<robot name={quoteattr("dcnlp_arm")}>',
           '  <link name="base_link"/>']
    for name, length, mass in zip(LINK_NAMES, lengths, masses):
        com, inertia = _rod(length, mass)
        out += [
            f'  <link name="{name}">',
            "    <inertial>",
            f'      <origin xyz="{com!r} 0 0" rpy="0 0 0"/>',
            f'      <mass value="{mass!r}"/>',
            f'      <inertia ixx="0" ixy="0" ixz="0" iyy="{inertia!r}" iyz="0"'
            f' izz="{inertia!r}"/>',
            "    </inertial>",
            "    <visual>",
            f'      <origin xyz="{com!r} 0 0" rpy="0 1.5707963267948966 0"/>',
            f'      <geometry><cylinder radius="0.03" length="{length!r}"/></geometry>',
            "    </visual>",
            "  </link>"]
    out.append('  <link name="end_effector"/>')
    joints = (("joint1", "base_link", "link1", "0 0 0", "0 0 0", "0 0 1"),
              ("joint2", "link1", "link2", f"{l1!r} 0 0", "0 0 -1.5707963267948966", "0 1 0"),
              ("joint3", "link2", "link3", f"{l2!r} 0 0", "0 0 0", "0 1 0"))
    for name, parent, child, xyz, rpy, axis in joints:
        out += [f'  <joint name="{name}" type="continuous">',
                f'    <parent link="{parent}"/>', f'    <child link="{child}"/>',
                f'    <origin xyz="{xyz}" rpy="{rpy}"/>', f'    <axis xyz="{axis}"/>',
                "  </joint>"]
    out += ['  <joint name="tool" type="fixed">', '    <parent link="link3"/>',
            '    <child link="end_effector"/>', f'    <origin xyz="{l3!r} 0 0" rpy="0 0 0"/>',
            "  </joint>", "</robot>", ""]
    return "\n".join(out)
