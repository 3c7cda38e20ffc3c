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
    <body name="torso/0" pos="0 0 0.84">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="1000"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/18" pos="0.0 0.0 -0.1">
        <joint name="limbx/18" type="hinge" class="normal_joint" range="-60 60" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
        <joint name="limby/18" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
        <geom name="limb/18" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
        <site name="limb/mid/18" class="growth_site" pos="0.0 0.0 -0.2"/>
        <site name="limb/btm/18" class="growth_site" pos="0.0 0.0 -0.35"/>
        <site name="limb/btm_pos/18" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
        <site name="limb/touch/18" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
      </body>
      <body name="limb/20" pos="0.0 0.1 0.0">
        <joint name="limbx/20" type="hinge" class="normal_joint" range="-30 0" pos="0.0 -0.05 0.0" axis="1.0 0.0 0.0"/>
        <geom name="limb/20" type="capsule" fromto="0.0 0.0 0.0 0.0 0.45 0.0" size="0.05" density="900"/>
        <site name="limb/mid/20" class="mirror_growth_site" pos="0.0 0.25 0.0"/>
        <site name="limb/btm/20" class="mirror_growth_site" pos="0.0 0.45 0.0"/>
        <site name="limb/btm_pos/20" class="btm_pos_site" pos="0.0 0.5 0.0"/>
        <site name="limb/touch/20" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.45 0.0" type="capsule"/>
        <body name="limb/24" pos="0.0 0.45 -0.05">
          <joint name="limby/24" type="hinge" class="normal_joint" range="-60 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/24" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
          <site name="limb/mid/24" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
          <site name="limb/btm/24" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
          <site name="limb/btm_pos/24" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
          <site name="limb/touch/24" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
          <body name="limb/28" pos="0.04 0.0 -0.24">
            <joint name="limbx/28" type="hinge" class="normal_joint" range="0 90" pos="-0.04 0.0 0.04" axis="0.7071 0.0 0.7071"/>
            <joint name="limby/28" type="hinge" class="normal_joint" range="-60 60" pos="-0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
            <geom name="limb/28" type="capsule" fromto="0.0 0.0 0.0 0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/28" class="mirror_growth_site" pos="0.18 0.0 -0.18"/>
            <site name="limb/btm/28" class="mirror_growth_site" pos="0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/28" class="btm_pos_site" pos="0.35 0.0 -0.35"/>
            <site name="limb/touch/28" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
        <body name="limb/26" pos="-0.04 0.25 -0.04">
          <joint name="limbx/26" type="hinge" class="normal_joint" range="0 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
          <joint name="limby/26" type="hinge" class="normal_joint" range="0 45" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
          <geom name="limb/26" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
          <site name="limb/mid/26" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
          <site name="limb/btm/26" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
          <site name="limb/btm_pos/26" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
          <site name="limb/touch/26" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
        </body>
      </body>
      <body name="limb/21" pos="0.0 -0.1 0.0">
        <joint name="limbx/21" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.05 0.0" axis="1.0 0.0 0.0"/>
        <geom name="limb/21" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" size="0.05" density="900"/>
        <site name="limb/mid/21" class="mirror_growth_site" pos="0.0 -0.25 0.0"/>
        <site name="limb/btm/21" class="mirror_growth_site" pos="0.0 -0.45 0.0"/>
        <site name="limb/btm_pos/21" class="btm_pos_site" pos="0.0 -0.5 0.0"/>
        <site name="limb/touch/21" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.45 0.0" type="capsule"/>
        <body name="limb/25" pos="0.0 -0.45 -0.05">
          <joint name="limby/25" type="hinge" class="normal_joint" range="-60 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/25" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
          <site name="limb/mid/25" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
          <site name="limb/btm/25" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
          <site name="limb/btm_pos/25" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
          <site name="limb/touch/25" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
          <body name="limb/29" pos="0.04 0.0 -0.24">
            <joint name="limbx/29" type="hinge" class="normal_joint" range="0 90" pos="-0.04 0.0 0.04" axis="0.7071 0.0 0.7071"/>
            <joint name="limby/29" type="hinge" class="normal_joint" range="-60 60" pos="-0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
            <geom name="limb/29" type="capsule" fromto="0.0 0.0 0.0 0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/29" class="mirror_growth_site" pos="0.18 0.0 -0.18"/>
            <site name="limb/btm/29" class="mirror_growth_site" pos="0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/29" class="btm_pos_site" pos="0.35 0.0 -0.35"/>
            <site name="limb/touch/29" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
        <body name="limb/27" pos="-0.04 -0.25 -0.04">
          <joint name="limbx/27" type="hinge" class="normal_joint" range="0 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
          <joint name="limby/27" type="hinge" class="normal_joint" range="0 45" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
          <geom name="limb/27" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
          <site name="limb/mid/27" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
          <site name="limb/btm/27" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
          <site name="limb/btm_pos/27" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
          <site name="limb/touch/27" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limbx/18" gear="150" name="limbx/18"/>
    <motor joint="limby/18" gear="300" name="limby/18"/>
    <motor joint="limbx/20" gear="150" name="limbx/20"/>
    <motor joint="limby/24" gear="250" name="limby/24"/>
    <motor joint="limbx/28" gear="200" name="limbx/28"/>
    <motor joint="limby/28" gear="300" name="limby/28"/>
    <motor joint="limbx/26" gear="250" name="limbx/26"/>
    <motor joint="limby/26" gear="250" name="limby/26"/>
    <motor joint="limbx/21" gear="150" name="limbx/21"/>
    <motor joint="limby/25" gear="250" name="limby/25"/>
    <motor joint="limbx/29" gear="200" name="limbx/29"/>
    <motor joint="limby/29" gear="300" name="limby/29"/>
    <motor joint="limbx/27" gear="250" name="limbx/27"/>
    <motor joint="limby/27" gear="250" name="limby/27"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/18" site="limb/touch/18"/>
    <touch name="limb/20" site="limb/touch/20"/>
    <touch name="limb/24" site="limb/touch/24"/>
    <touch name="limb/28" site="limb/touch/28"/>
    <touch name="limb/26" site="limb/touch/26"/>
    <touch name="limb/21" site="limb/touch/21"/>
    <touch name="limb/25" site="limb/touch/25"/>
    <touch name="limb/29" site="limb/touch/29"/>
    <touch name="limb/27" site="limb/touch/27"/>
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
