<!--
  The 1-DOF jumping platform of the EVRR-K experiment (evrr_model.md §4, §7) for MuJoCo: an
  independent multibody model of what evrr_control.model.plant.PlatformPlant integrates.

  Geometry of the shipped platform (config/platform_1dof.yaml): l1 = l2 = 0.42 m, uniform links
  (CoM at mid-length, inertia m l^2 / 12 about the CoM), shank 3.16 kg, thigh 1.77 kg, torso
  (the load at the hip) 20 kg.  evrr_control.sim_mujoco.mjcf writes a platform's parameters
  into the named elements below before compiling (write_params=True, the default) and then
  compares the compiled model with them; with write_params=False a disagreement is refused.

  Frames: z up, x forward, the knee bends forward (x > 0); hinges turn about +y.
  The tree: world -> shank (slide "rail" + hinge "ankle") -> thigh (hinge "knee") -> torso
  (welded at the hip).  The ankle hinge's angle is the shank's angle from the vertical, the
  knee hinge's angle is the model's q2 (0 = straight, negative = flexed).  With l1 = l2 the
  hip stays above the ankle when ankle = -q2/2 (isosceles triangle): the joint equality below.

  Why the slide carries the ankle and not the hip: the platform's track keeps both the hip and
  the ankle on one vertical line (the plant's assumption, stance and flight), so either can be
  the slide's body.  MuJoCo's constraint accelerations omit the term Jdot*qdot; with the hip on
  the slide the foot-ground contact's Jacobian depends on q2 and that omitted term
  (1/2 l cos(q2/2) q2_dot^2, ~80 m/s^2 late in the burst) lifts the foot a few micrometres off
  the ground in stance, so the contact chatters (on/off every few substeps).  With the slide
  at the ankle the contact's Jacobian is constant (the foot only translates vertically) and the
  equality is linear: every constraint Jacobian is constant, nothing is omitted.  The rail
  friction still acts on the hip's vertical speed (a force on the torso body, plant.py).

  Masses come from the explicit <inertial> elements only (inertiafromgeom="false"); the geoms
  are for looking, except the foot.
-->
<mujoco model="evrr_platform_1dof">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>

  <!-- timestep = control period / substeps (1 ms / 5), rewritten by the builder, as is the
       integrator: RK4 (plant.py says why not the semi-implicit Euler, and why 5). -->
  <option timestep="0.0002" gravity="0 0 -9.81" integrator="RK4" cone="pyramidal"
          solver="Newton" iterations="50" tolerance="1e-12"/>

  <default>
    <!-- Geoms are visual unless they say otherwise; the foot-ground contact is frictionless
         (condim 1): the platform's track holds everything horizontally. -->
    <geom contype="0" conaffinity="0" condim="1"/>
  </default>

  <!-- Contact and equality: stiff, nearly hard soft constraints.  solimp d = 0.9999 at any
       violation: MuJoCo's constraint acceleration is a1 = (1 - d) a0 + d a_ref, so the ground
       force follows the unconstrained acceleration a0 almost exactly and is released (the
       foot leaves) when the plant's exact constraint force reaches zero: take-off within one
       substep.  solref time constant 0.0004 s = 2 x timestep, the stiffest MuJoCo allows
       (refsafe); the builder rewrites it to 2 x its own timestep.  Damping ratio 1: no bounce
       (the plant's touchdown is plastic, ground_restitution = 0). -->

  <worldbody>
    <!-- The ground: a plane a foot radius below z = 0, so the ankle stands at z = 0 on contact
         (heights above the ground, as the plant reports them). -->
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.01" contype="1" conaffinity="1"
          solref="0.0004 1" solimp="0.9999 0.9999 0.001 0.5 2" rgba="0.8 0.8 0.8 1"/>
    <light pos="0 -2 2" dir="0 1 -1"/>

    <!-- Shank (l1, m1): from the ankle up to the knee; CoM a1 above the ankle. -->
    <body name="shank" pos="0 0 0">
      <joint name="rail" type="slide" axis="0 0 1"/>
      <joint name="ankle" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0.21" mass="3.16" diaginertia="0.046452 0.046452 1e-09"/>
      <geom name="shank" type="capsule" fromto="0 0 0 0 0 0.42" size="0.02"
            rgba="0.7 0.5 0.3 1"/>
      <!-- The foot: a small sphere centred on the ankle, the only geom touching the ground.
           Its contact normal's Jacobian is the rail's alone (the sphere's turning moves the
           contact point only sideways). -->
      <geom name="foot" type="sphere" size="0.01" pos="0 0 0" contype="1" conaffinity="1"
            solref="0.0004 1" solimp="0.9999 0.9999 0.001 0.5 2" rgba="0.2 0.2 0.2 1"/>

      <!-- Thigh (l2, m2): from the knee up to the hip; CoM a2 above the knee.  The knee range
           is the hard stops [q2_min, q2_max]: MuJoCo's limit constraint.  Its solreflimit is
           rewritten at run time (direct form: minus the plant's stop stiffness and damping
           per unit effective knee inertia at the nearer stop, see plant.py). -->
      <body name="thigh" pos="0 0 0.42">
        <joint name="knee" type="hinge" axis="0 1 0" range="-2.8 -0.05"
               solreflimit="-66700 -667" solimplimit="0.9999 0.9999 0.001 0.5 2"/>
        <inertial pos="0 0 0.21" mass="1.77" diaginertia="0.026019 0.026019 1e-09"/>
        <geom name="thigh" type="capsule" fromto="0 0 0 0 0 0.42" size="0.025"
              rgba="0.7 0.4 0.3 1"/>

        <!-- The torso: the load m3 at the hip, welded to the thigh's end.  The plant's torso
             only translates; here it turns with the thigh, so it is a point mass (its own
             rotational inertia ~0, the compiler needs it positive). -->
        <body name="torso" pos="0 0 0.42">
          <inertial pos="0 0 0" mass="20" diaginertia="1e-09 1e-09 1e-09"/>
          <geom name="torso" type="box" size="0.06 0.06 0.04" rgba="0.3 0.3 0.7 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- ankle = -q2/2 (polycoef: joint1 = c0 + c1 joint2 + ...): the hip above the ankle,
         exact for l1 = l2.  The builder refuses l1 != l2 (the coupling is then not linear). -->
    <joint name="hip_over_ankle" joint1="ankle" joint2="knee" polycoef="0 -0.5 0 0 0"
           solref="0.0004 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
  </equality>
</mujoco>
