<!-- Unitree Go2 with an ARX5 arm on its back, authored for this project from ../shared/facts/robot-go2-arx5.md.

Primitive geoms only. Masses: the official UMI-on-Legs URDF (total 18.877 kg); COMs and inertias: MuJoCo
Menagerie go2 / arx_l5 (their inertias scaled by official mass / Menagerie mass where the masses differ).
Joint order of the tree (= qpos, qvel and actuator order): FL, FR, RL, RR legs (hip, thigh, calf), then arm
joint1..joint6. This is the robot spec's order; the Unitree SDK's FR, FL, RR, RL order exists only in spec.py.

The gripper is not a joint: its fingers are fixed geoms on link6, as in the official simulation. The fingers'
65 g each and their 0-88 mm travel do not matter to whole-body tracking, and a free finger DOF that nothing
controls would only add a stiff sub-system; the commanded gripper width is passed through to joints/state.

Self-collisions are off (robot geoms: contype 2, conaffinity 1; the floor in scene.xml: contype 1, conaffinity 2).
Values in this file that spec.py also states (ranges, torque limits, default pose) are checked against it by
tests/test_robot_model.py: the spec is the source of truth, this file must agree with it. -->
<mujoco model="go2_arx5">
  <compiler angle="radian" autolimits="true"/>
  <!-- ls_iterations 20: with 10, MuJoCo Warp at 4096 worlds reported worlds hitting the line-search limit. -->
  <!-- Elliptic cones (impratio 1): with pyramidal cones the contact goes soft as friction grows (at mu = 3 the
       robot sinks 0.1 m into the floor, at mu = 8 it lies on it), and training randomises mu over [0.1, 8]. -->
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="1" iterations="20" ls_iterations="20"/>

  <default>
    <default class="go2_arx5">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <joint axis="0 1 0" damping="2" armature="0.01" frictionloss="0.2"/>
      <motor ctrlrange="-23.7 23.7"/>
      <site group="4"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="front_thigh">
        <joint range="-1.5708 3.4907"/>
      </default>
      <default class="rear_thigh">
        <joint range="-0.5236 4.5379"/>
      </default>
      <default class="calf">
        <joint range="-2.7227 -0.83776"/>
        <motor ctrlrange="-45.43 45.43"/>
      </default>
      <default class="arm">
        <!-- Menagerie arx_l5: armature 0.005, frictionloss 0.3; a little viscous damping (not in the facts) -->
        <joint damping="0.1" armature="0.005" frictionloss="0.3"/>
      </default>
      <default class="collision">
        <geom contype="2" conaffinity="1" group="2"/>
        <default class="foot">
          <!-- friction (0.8, 0.02, 0.01) as Menagerie; condim 3 (the usual RL choice) instead of Menagerie's 6 -->
          <geom type="sphere" size="0.022" condim="3" friction="0.8 0.02 0.01" priority="1" rgba=".1 .1 .1 1"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0.3" childclass="go2_arx5">
      <inertial pos="0.021112 0 -0.005366" quat="-0.000543471 0.713435 -0.00173769 0.700719" mass="6.921"
        diaginertia="0.107027 0.0980771 0.0244531"/>
      <freejoint name="floating_base"/>
      <geom name="trunk" class="collision" type="box" size="0.19 0.0465 0.057" rgba=".2 .2 .22 1"/>
      <geom name="head" class="collision" type="cylinder" size="0.05 0.045" pos="0.285 0 0.01" zaxis="0 1 0" rgba=".2 .2 .22 1"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom name="FL_hip" class="collision" type="cylinder" size="0.046 0.02" pos="0 0.08 0" zaxis="0 1 0" rgba=".35 .35 .38 1"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FL_thigh_joint" class="front_thigh"/>
          <geom name="FL_thigh" class="collision" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065" rgba=".7 .72 .78 1"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <!-- official calf mass 0.154 (+ foot 0.04 below); COM from Menagerie, inertia scaled by 0.154/0.241352 -->
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.154" diaginertia="0.000950795 0.000933866 3.39071e-05"/>
            <joint name="FL_calf_joint" class="calf"/>
            <geom name="FL_calf" class="collision" type="capsule" size="0.012" fromto="0.01 0 -0.01 0.004 0 -0.18" rgba=".2 .2 .22 1"/>
            <body name="FL_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="7.744e-06 7.744e-06 7.744e-06"/>
              <geom name="FL_foot" class="foot"/>
              <site name="FL_foot" type="sphere" size="0.026"/>
            </body>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom name="FR_hip" class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.08 0" zaxis="0 1 0" rgba=".35 .35 .38 1"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FR_thigh_joint" class="front_thigh"/>
          <geom name="FR_thigh" class="collision" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065" rgba=".7 .72 .78 1"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <!-- official calf mass 0.154 (+ foot 0.04 below); COM from Menagerie, inertia scaled by 0.154/0.241352 -->
            <inertial pos="0.00629595 0.000622121 -0.141417" mass="0.154" diaginertia="0.000950795 0.000933866 3.39071e-05"/>
            <joint name="FR_calf_joint" class="calf"/>
            <geom name="FR_calf" class="collision" type="capsule" size="0.012" fromto="0.01 0 -0.01 0.004 0 -0.18" rgba=".2 .2 .22 1"/>
            <body name="FR_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="7.744e-06 7.744e-06 7.744e-06"/>
              <geom name="FR_foot" class="foot"/>
              <site name="FR_foot" type="sphere" size="0.026"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom name="RL_hip" class="collision" type="cylinder" size="0.046 0.02" pos="0 0.08 0" zaxis="0 1 0" rgba=".35 .35 .38 1"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RL_thigh_joint" class="rear_thigh"/>
          <geom name="RL_thigh" class="collision" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065" rgba=".7 .72 .78 1"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <!-- official calf mass 0.154 (+ foot 0.04 below); COM from Menagerie, inertia scaled by 0.154/0.241352 -->
            <inertial pos="0.00629595 -0.000622121 -0.141417" mass="0.154" diaginertia="0.000950795 0.000933866 3.39071e-05"/>
            <joint name="RL_calf_joint" class="calf"/>
            <geom name="RL_calf" class="collision" type="capsule" size="0.012" fromto="0.01 0 -0.01 0.004 0 -0.18" rgba=".2 .2 .22 1"/>
            <body name="RL_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="7.744e-06 7.744e-06 7.744e-06"/>
              <geom name="RL_foot" class="foot"/>
              <site name="RL_foot" type="sphere" size="0.026"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom name="RR_hip" class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.08 0" zaxis="0 1 0" rgba=".35 .35 .38 1"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RR_thigh_joint" class="rear_thigh"/>
          <geom name="RR_thigh" class="collision" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065" rgba=".7 .72 .78 1"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <!-- official calf mass 0.154 (+ foot 0.04 below); COM from Menagerie, inertia scaled by 0.154/0.241352 -->
            <inertial pos="0.00629595 0.000622121 -0.141417" mass="0.154" diaginertia="0.000950795 0.000933866 3.39071e-05"/>
            <joint name="RR_calf_joint" class="calf"/>
            <geom name="RR_calf" class="collision" type="capsule" size="0.012" fromto="0.01 0 -0.01 0.004 0 -0.18" rgba=".2 .2 .22 1"/>
            <body name="RR_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="7.744e-06 7.744e-06 7.744e-06"/>
              <geom name="RR_foot" class="foot"/>
              <site name="RR_foot" type="sphere" size="0.026"/>
            </body>
          </body>
        </body>
      </body>
      <!-- ARX5 arm; base fixed at (0.085, 0, 0.094) in the trunk frame (official "x85_z94" URDF) -->
      <body name="arm_base" pos="0.085 0 0.094">
        <inertial pos="0 0 0.025" mass="0.428" diaginertia="0.00026 0.00026 0.00034"/>
        <geom name="arm_base" class="collision" type="cylinder" size="0.045 0.025" pos="0 0 0.025" rgba=".15 .15 .15 1"/>
        <body name="link1" pos="0 0 0.0565">
          <inertial pos="0.0050395 -0.0077407 0.020897" quat="0.632157 0.714526 -0.263733 0.142391" mass="0.064"
            diaginertia="7.86381e-05 6.21597e-05 3.1096e-05"/>
          <joint name="joint1" class="arm" axis="0 0 1" range="-3.14159 3.14159"/>
          <geom name="link1" class="collision" type="cylinder" size="0.035 0.025" pos="0.01 0 0.025" rgba=".15 .15 .15 1"/>
          <body name="link2" pos="0.02 0 0.047">
            <inertial pos="-0.12992 -0.0011822 -2.6366e-05" quat="0.501263 0.501263 0.498734 0.498734" mass="1.165"
              diaginertia="0.016006 0.0159959 0.00063128"/>
            <joint name="joint2" class="arm" axis="0 1 0" range="0 3.665"/>
            <geom name="link2" class="collision" type="capsule" size="0.03" fromto="-0.02 0 0 -0.244 0 0" rgba=".15 .15 .15 1"/>
            <body name="link3" pos="-0.264 0 0" quat="0 1 0 0">
              <inertial pos="0.16181 0.0011723 -0.05455" quat="0.518857 0.484372 0.465704 0.52848" mass="0.546"
                diaginertia="0.0055137 0.00546251 0.000485099"/>
              <joint name="joint3" class="arm" axis="0 1 0" range="0 3.14159"/>
              <geom name="link3" class="collision" type="capsule" size="0.025" fromto="0.03 0 -0.02 0.22 0 -0.06" rgba=".15 .15 .15 1"/>
              <body name="link4" pos="0.245 -5e-05 -0.06">
                <inertial pos="0.041751 0.0054236 -0.03337" quat="0.919386 -0.0641253 0.311071 -0.23206" mass="0.1"
                  diaginertia="0.000243881 0.000189282 8.16369e-05"/>
                <joint name="joint4" class="arm" axis="0 1 0" range="-1.5708 1.5708"/>
                <geom name="link4" class="collision" type="capsule" size="0.025" fromto="0.01 0 -0.01 0.065 0 -0.075" rgba=".15 .15 .15 1"/>
                <body name="link5" pos="0.073914 5e-05 -0.083391">
                  <inertial pos="-8.3435e-05 -1.5428e-05 0.052216" quat="0.998247 0 -0.0591776 0" mass="0.655"
                    diaginertia="0.000873658 0.000844484 0.000259185"/>
                  <joint name="joint5" class="arm" axis="0 0 1" range="-1.5708 1.5708"/>
                  <geom name="link5" class="collision" type="capsule" size="0.03" fromto="0 0 0.02 0.02 0 0.07" rgba=".15 .15 .15 1"/>
                  <body name="link6" pos="0.025286 0 0.083391" quat="0 1 0 0">
                    <!-- 0.902 kg = link6 + gripper + GoPro (official). COM: mass-weighted estimate of link6 (0.441 kg at
                         Menagerie's COM), fingers (0.13 kg near x 0.087) and GoPro (the rest, at its box centre);
                         inertia: Menagerie link6 scaled by 0.902 / 0.44089. -->
                    <inertial pos="0.0388 -0.0073 0.0312" mass="0.902" diaginertia="0.00102293 0.000777427 0.000572841"/>
                    <joint name="joint6" class="arm" axis="1 0 0" range="-1.5708 1.5708"/>
                    <geom name="link6" class="collision" type="box" size="0.045 0.035 0.03" pos="0.045 0 0" rgba=".15 .15 .15 1"/>
                    <geom name="gopro" class="collision" type="box" size="0.017 0.0355 0.0275" pos="0.016 -0.02 0.085" rgba=".05 .05 .05 1"/>
                    <geom name="gripper_left" class="collision" type="box" size="0.055 0.004 0.012" pos="0.155 0.03 0" rgba=".5 .5 .55 1"/>
                    <geom name="gripper_right" class="collision" type="box" size="0.055 0.004 0.012" pos="0.155 -0.03 0" rgba=".5 .5 .55 1"/>
                    <!-- TCP in the UMI convention (z forward out of the gripper), 0.22 m along link6's x axis as the
                         official end_effector link (rpy -pi/2, 0, -pi/2); arx5-sdk's GoPro model says 0.225 m. -->
                    <site name="tcp" pos="0.22 0 0" quat="0.5 -0.5 0.5 -0.5" size="0.01"/>
                    <!-- A payload held at the TCP: massless until a perturbation gives it a mass (body_mass). -->
                    <body name="payload" pos="0.22 0 0">
                      <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>
                    </body>
                    <!-- Wrist camera (GoPro): the UMI TCP is [0, 0.086, 0.21965] m from it in the camera frame
                         (x right, y down, z forward), whose axes are the TCP's, so it sits at TCP - that offset.
                         MuJoCo cameras look along -z with y up: xyaxes give x = -y6, y = +z6. GoPro-like 90 deg fovy. -->
                    <camera name="wrist_camera" pos="0.00035 0 0.086" xyaxes="0 -1 0 0 0 1" fovy="90"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Torque motors in the spec's joint order; ctrlrange = the hardware torque limits (spec.py). The PD law
         runs in the simulator service at physics rate and writes ctrl. -->
    <motor name="FL_hip" joint="FL_hip_joint" class="abduction"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="front_thigh"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="calf"/>
    <motor name="FR_hip" joint="FR_hip_joint" class="abduction"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="front_thigh"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="calf"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="abduction"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="rear_thigh"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="calf"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="abduction"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="rear_thigh"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="calf"/>
    <motor name="joint1" joint="joint1" class="arm" ctrlrange="-30 30"/>
    <motor name="joint2" joint="joint2" class="arm" ctrlrange="-40 40"/>
    <motor name="joint3" joint="joint3" class="arm" ctrlrange="-30 30"/>
    <motor name="joint4" joint="joint4" class="arm" ctrlrange="-15 15"/>
    <motor name="joint5" joint="joint5" class="arm" ctrlrange="-10 10"/>
    <motor name="joint6" joint="joint6" class="arm" ctrlrange="-10 10"/>
  </actuator>

  <keyframe>
    <!-- Standing at the default joint offsets (spec.py); trunk level, 6 mm above the front feet's contact
         height, so the robot settles onto all four feet. -->
    <key name="home" qpos="0 0 0.33 1 0 0 0  0.1 0.8 -1.5  -0.1 0.8 -1.5  0.1 1.0 -1.5  -0.1 1.0 -1.5  0 0.3 0.5 0 0 0"/>
  </keyframe>

  <sensor>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
    <!-- Foot normal force, N (sum over the contacts inside the site sphere around each foot). -->
    <touch name="FL_foot_touch" site="FL_foot"/>
    <touch name="FR_foot_touch" site="FR_foot"/>
    <touch name="RL_foot_touch" site="RL_foot"/>
    <touch name="RR_foot_touch" site="RR_foot"/>
    <!-- Contacts of every other collision body: count and net force (world frame), for the non-foot contact
         check and termination. -->
    <contact name="base_contact" body1="base" data="found force" reduce="netforce" num="1"/>
    <contact name="FL_hip_contact" body1="FL_hip" data="found force" reduce="netforce" num="1"/>
    <contact name="FL_thigh_contact" body1="FL_thigh" data="found force" reduce="netforce" num="1"/>
    <contact name="FL_calf_contact" body1="FL_calf" data="found force" reduce="netforce" num="1"/>
    <contact name="FR_hip_contact" body1="FR_hip" data="found force" reduce="netforce" num="1"/>
    <contact name="FR_thigh_contact" body1="FR_thigh" data="found force" reduce="netforce" num="1"/>
    <contact name="FR_calf_contact" body1="FR_calf" data="found force" reduce="netforce" num="1"/>
    <contact name="RL_hip_contact" body1="RL_hip" data="found force" reduce="netforce" num="1"/>
    <contact name="RL_thigh_contact" body1="RL_thigh" data="found force" reduce="netforce" num="1"/>
    <contact name="RL_calf_contact" body1="RL_calf" data="found force" reduce="netforce" num="1"/>
    <contact name="RR_hip_contact" body1="RR_hip" data="found force" reduce="netforce" num="1"/>
    <contact name="RR_thigh_contact" body1="RR_thigh" data="found force" reduce="netforce" num="1"/>
    <contact name="RR_calf_contact" body1="RR_calf" data="found force" reduce="netforce" num="1"/>
    <contact name="arm_base_contact" body1="arm_base" data="found force" reduce="netforce" num="1"/>
    <contact name="link1_contact" body1="link1" data="found force" reduce="netforce" num="1"/>
    <contact name="link2_contact" body1="link2" data="found force" reduce="netforce" num="1"/>
    <contact name="link3_contact" body1="link3" data="found force" reduce="netforce" num="1"/>
    <contact name="link4_contact" body1="link4" data="found force" reduce="netforce" num="1"/>
    <contact name="link5_contact" body1="link5" data="found force" reduce="netforce" num="1"/>
    <contact name="link6_contact" body1="link6" data="found force" reduce="netforce" num="1"/>
  </sensor>
</mujoco>
