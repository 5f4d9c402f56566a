<!-- The simulated world of the go2_arx5: the robot on a flat floor. Loaded by the simulator service, training and
     `umi sim check`. -->
<mujoco model="go2_arx5 scene">
  <include file="go2_arx5.xml"/>

  <statistic center="0 0 0.3" extent="1.2"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.35 0.35 0.35" specular="0 0 0"/>
    <global offwidth="640" offheight="480"/>
    <!-- Headless rendering is software (llvmpipe) on machines without a GPU: no shadows, no multisampling and
         no floor reflection make it about ten times faster there (render time: umi bench sim). -->
    <quality shadowsize="0" offsamples="0"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.1 0.15 0.25" width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.38 0.42" rgb2="0.25 0.27 0.3" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor" contype="1" conaffinity="2" condim="3"/>
    <!-- Something for the wrist camera to look at: a table with a cup, its near edge 0.75 m ahead of the robot's
         start. Not nearer: a toss's targets reach ~0.75 m forward, and a controller that steps into one took its
         head into the edge of the table at 0.5 m (docs/wbc.md, "The default"). -->
    <body name="table" pos="1.0 0 0">
      <geom name="table_top" type="box" size="0.25 0.35 0.01" pos="0 0 0.3" rgba="0.55 0.4 0.25 1" contype="1" conaffinity="2"/>
      <geom name="table_leg" type="box" size="0.03 0.03 0.145" pos="0 0 0.145" rgba="0.45 0.3 0.2 1" contype="1" conaffinity="2"/>
      <geom name="cup" type="cylinder" size="0.035 0.05" pos="-0.1 0.05 0.36" rgba="0.85 0.15 0.15 1" contype="1" conaffinity="2"/>
    </body>
    <!-- The object of a toss or a pick (umi_sim.prop moves it: on its place before the grasp, in the fingers until
         the release, thrown after): a mocap body, drawn but without contacts. Out of sight below the floor unless
         the simulator (params.prop) or a demonstration places it; its size is set where it is placed. -->
    <body name="prop" mocap="true" pos="0 0 -1">
      <geom name="prop" type="box" size="0.02 0.02 0.02" rgba="0.15 0.55 0.95 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
