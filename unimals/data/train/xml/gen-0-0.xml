<?xml version='1.0' encoding='UTF-8'?>
<mujoco model="unimal">
  <compiler angle="degree"/>
  <size njmax="2000" nconmax="500"/>
  <option timestep="0.005">
    <flag filterparent="disable"/>
  </option>
  <default>
    <!-- motors: torque = gear * ctrl, ctrl in [-1, 1] -->
    <motor ctrlrange="-1 1" ctrllimited="true"/>
    <!-- joint classes -->
    <default class="normal_joint">
      <joint type="hinge" damping="1" stiffness="1" armature="1" limited="true" range="-120 120" solimplimit="0 0.99 0.01"/>
    </default>
    <default class="walker_joint">
      <joint type="hinge" damping="0.2" stiffness="1" armature=".01" limited="true" range="-120 120" solimplimit="0 0.99 0.01"/>
    </default>
    <default class="stiff_joint">
      <joint type="hinge" damping="5" stiffness="10" armature=".01" limited="true" solimplimit="0 0.99 0.01"/>
    </default>
    <default class="free">
      <joint limited="false" damping="0" armature="0" stiffness="0"/>
    </default>
    <default class="growth_site">
      <site size="1e-6 1e-6 1e-6"/>
    </default>
    <default class="torso_growth_site">
      <site size="1e-6 1e-6 1e-6"/>
    </default>
    <default class="mirror_growth_site">
      <site size="1e-6 1e-6 1e-6"/>
    </default>
    <default class="btm_pos_site">
      <site size="1e-6 1e-6 1e-6"/>
    </default>
    <default class="box_face_site">
      <site size="1e-6 1e-6 1e-6"/>
    </default>
    <default class="imu_vel">
      <site type="box" size="0.05" rgba="1 0 0 1"/>
    </default>
    <default class="touch_site">
      <site group="3" rgba="0 0 1 .3"/>
    </default>
    <!-- geoms -->
    <geom type="capsule" condim="3" friction="0.7 0.1 0.1" material="self"/>
  </default>
  <worldbody>
    <light diffuse="1 1 1" directional="true" pos="0 0 8" dir="0 0 -1" specular=".1 .1 .1"/>
    <!-- no floor: z = 0 is the floor level the robot stands on -->
    <body name="torso/0" pos="0 0 0.62">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="700"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/9" pos="0.0 0.1 0.0">
        <joint name="limby/9" type="hinge" class="normal_joint" range="-45 0" pos="0.0 -0.05 0.0" axis="0.0 0.0 1.0"/>
        <geom name="limb/9" type="capsule" fromto="0.0 0.0 0.0 0.0 0.45 0.0" size="0.05" density="900"/>
        <site name="limb/mid/9" class="mirror_growth_site" pos="0.0 0.25 0.0"/>
        <site name="limb/btm/9" class="mirror_growth_site" pos="0.0 0.45 0.0"/>
        <site name="limb/btm_pos/9" class="btm_pos_site" pos="0.0 0.5 0.0"/>
        <site name="limb/touch/9" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.45 0.0" type="capsule"/>
        <body name="limb/44" pos="0.05 0.45 0.0">
          <joint name="limbx/44" type="hinge" class="normal_joint" range="-30 60" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <geom name="limb/44" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="900"/>
          <site name="limb/mid/44" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
          <site name="limb/btm/44" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
          <site name="limb/btm_pos/44" class="btm_pos_site" pos="0.4 0.0 0.0"/>
          <site name="limb/touch/44" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
          <body name="limb/48" pos="0.16 0.0 -0.04">
            <joint name="limbx/48" type="hinge" class="normal_joint" range="-45 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
            <joint name="limby/48" type="hinge" class="normal_joint" range="-30 30" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
            <geom name="limb/48" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/48" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
            <site name="limb/btm/48" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/48" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
            <site name="limb/touch/48" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/10" pos="0.0 -0.1 0.0">
        <joint name="limby/10" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.05 0.0" axis="0.0 0.0 -1.0"/>
        <geom name="limb/10" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" size="0.05" density="900"/>
        <site name="limb/mid/10" class="mirror_growth_site" pos="0.0 -0.25 0.0"/>
        <site name="limb/btm/10" class="mirror_growth_site" pos="0.0 -0.45 0.0"/>
        <site name="limb/btm_pos/10" class="btm_pos_site" pos="0.0 -0.5 0.0"/>
        <site name="limb/touch/10" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" type="capsule"/>
        <body name="limb/43" pos="0.05 -0.45 0.0">
          <joint name="limbx/43" type="hinge" class="normal_joint" range="-30 60" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <geom name="limb/43" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="900"/>
          <site name="limb/mid/43" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
          <site name="limb/btm/43" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
          <site name="limb/btm_pos/43" class="btm_pos_site" pos="0.4 0.0 0.0"/>
          <site name="limb/touch/43" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
          <body name="limb/47" pos="0.16 0.0 -0.04">
            <joint name="limbx/47" type="hinge" class="normal_joint" range="-45 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
            <joint name="limby/47" type="hinge" class="normal_joint" range="-30 30" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
            <geom name="limb/47" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/47" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
            <site name="limb/btm/47" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/47" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
            <site name="limb/touch/47" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/42" pos="-0.07 0.0 -0.07">
        <joint name="limbx/42" type="hinge" class="normal_joint" range="-90 0" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
        <geom name="limb/42" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
        <site name="limb/mid/42" class="growth_site" pos="-0.18 0.0 -0.18"/>
        <site name="limb/btm/42" class="growth_site" pos="-0.32 0.0 -0.32"/>
        <site name="limb/btm_pos/42" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
        <site name="limb/touch/42" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
        <body name="limb/45" pos="-0.18 0.05 -0.18">
          <joint name="limbx/45" type="hinge" class="normal_joint" range="-30 60" pos="0.0 -0.05 0.0" axis="1.0 0.0 0.0"/>
          <geom name="limb/45" type="capsule" fromto="0.0 0.0 0.0 0.0 0.45 0.0" size="0.05" density="900"/>
          <site name="limb/mid/45" class="mirror_growth_site" pos="0.0 0.25 0.0"/>
          <site name="limb/btm/45" class="mirror_growth_site" pos="0.0 0.45 0.0"/>
          <site name="limb/btm_pos/45" class="btm_pos_site" pos="0.0 0.5 0.0"/>
          <site name="limb/touch/45" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.45 0.0" type="capsule"/>
        </body>
        <body name="limb/46" pos="-0.18 -0.05 -0.18">
          <joint name="limbx/46" type="hinge" class="normal_joint" range="-30 60" pos="0.0 0.05 0.0" axis="1.0 0.0 0.0"/>
          <geom name="limb/46" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" size="0.05" density="900"/>
          <site name="limb/mid/46" class="mirror_growth_site" pos="0.0 -0.25 0.0"/>
          <site name="limb/btm/46" class="mirror_growth_site" pos="0.0 -0.45 0.0"/>
          <site name="limb/btm_pos/46" class="btm_pos_site" pos="0.0 -0.5 0.0"/>
          <site name="limb/touch/46" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/9" gear="150" name="limby/9"/>
    <motor joint="limbx/44" gear="150" name="limbx/44"/>
    <motor joint="limbx/48" gear="250" name="limbx/48"/>
    <motor joint="limby/48" gear="300" name="limby/48"/>
    <motor joint="limby/10" gear="150" name="limby/10"/>
    <motor joint="limbx/43" gear="150" name="limbx/43"/>
    <motor joint="limbx/47" gear="250" name="limbx/47"/>
    <motor joint="limby/47" gear="300" name="limby/47"/>
    <motor joint="limbx/42" gear="300" name="limbx/42"/>
    <motor joint="limbx/45" gear="300" name="limbx/45"/>
    <motor joint="limbx/46" gear="300" name="limbx/46"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/9" site="limb/touch/9"/>
    <touch name="limb/44" site="limb/touch/44"/>
    <touch name="limb/48" site="limb/touch/48"/>
    <touch name="limb/10" site="limb/touch/10"/>
    <touch name="limb/43" site="limb/touch/43"/>
    <touch name="limb/47" site="limb/touch/47"/>
    <touch name="limb/42" site="limb/touch/42"/>
    <touch name="limb/45" site="limb/touch/45"/>
    <touch name="limb/46" site="limb/touch/46"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact/>
  <asset>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="self" rgba=".7 .5 .3 1"/>
  </asset>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4" width="300" height="300" mark="edge" markrgb=".2 .3 .4"/>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1=".4 .6 .8" rgb2="0 0 0" width="64" height="64"/>
  </asset>
  <visual>
    <headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular="0.1 0.1 0.1"/>
    <map znear=".01"/>
    <quality shadowsize="2048"/>
  </visual>
</mujoco>
