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
    <body name="torso/0" pos="0 0 0.75">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="500"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/17" pos="0.07 0.07 0.0">
        <joint name="limbx/17" type="hinge" class="normal_joint" range="0 45" pos="-0.04 -0.04 0.0" axis="0.5 -0.5 0.7071"/>
        <geom name="limb/17" type="capsule" fromto="0.0 0.0 0.0 0.32 0.32 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/17" class="mirror_growth_site" pos="0.18 0.18 0.0"/>
        <site name="limb/btm/17" class="mirror_growth_site" pos="0.32 0.32 0.0"/>
        <site name="limb/btm_pos/17" class="btm_pos_site" pos="0.35 0.35 0.0"/>
        <site name="limb/touch/17" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.32 0.32 0.0" type="capsule"/>
        <body name="limb/27" pos="0.32 0.32 -0.05">
          <joint name="limbx/27" type="hinge" class="normal_joint" range="-60 30" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
          <geom name="limb/27" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
          <site name="limb/mid/27" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
          <site name="limb/btm/27" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
          <site name="limb/btm_pos/27" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
          <site name="limb/touch/27" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
        </body>
        <body name="limb/29" pos="0.13 0.18 0.0">
          <joint name="limbx/29" type="hinge" class="normal_joint" range="0 90" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
          <joint name="limby/29" type="hinge" class="normal_joint" range="-45 45" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/29" type="capsule" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/29" class="mirror_growth_site" pos="-0.2 0.0 0.0"/>
          <site name="limb/btm/29" class="mirror_growth_site" pos="-0.35 0.0 0.0"/>
          <site name="limb/btm_pos/29" class="btm_pos_site" pos="-0.4 0.0 0.0"/>
          <site name="limb/touch/29" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" type="capsule"/>
        </body>
      </body>
      <body name="limb/18" pos="0.07 -0.07 0.0">
        <joint name="limbx/18" type="hinge" class="normal_joint" range="0 45" pos="-0.04 0.04 0.0" axis="0.5 0.5 0.7071"/>
        <geom name="limb/18" type="capsule" fromto="0.0 0.0 0.0 0.32 -0.32 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/18" class="mirror_growth_site" pos="0.18 -0.18 0.0"/>
        <site name="limb/btm/18" class="mirror_growth_site" pos="0.32 -0.32 0.0"/>
        <site name="limb/btm_pos/18" class="btm_pos_site" pos="0.35 -0.35 0.0"/>
        <site name="limb/touch/18" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.32 -0.32 0.0" type="capsule"/>
        <body name="limb/28" pos="0.32 -0.32 -0.05">
          <joint name="limbx/28" type="hinge" class="normal_joint" range="-60 30" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
          <geom name="limb/28" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
          <site name="limb/mid/28" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
          <site name="limb/btm/28" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
          <site name="limb/btm_pos/28" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
          <site name="limb/touch/28" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
        </body>
        <body name="limb/30" pos="0.13 -0.18 0.0">
          <joint name="limbx/30" type="hinge" class="normal_joint" range="0 90" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
          <joint name="limby/30" type="hinge" class="normal_joint" range="-45 45" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/30" type="capsule" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/30" class="mirror_growth_site" pos="-0.2 0.0 0.0"/>
          <site name="limb/btm/30" class="mirror_growth_site" pos="-0.35 0.0 0.0"/>
          <site name="limb/btm_pos/30" class="btm_pos_site" pos="-0.4 0.0 0.0"/>
          <site name="limb/touch/30" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" type="capsule"/>
        </body>
      </body>
      <body name="limb/25" pos="-0.05 0.05 -0.07">
        <joint name="limbx/25" type="hinge" class="normal_joint" range="0 90" pos="0.03 -0.02 0.04" axis="0.8635 0.1445 -0.4832"/>
        <joint name="limby/25" type="hinge" class="normal_joint" range="0 45" pos="0.03 -0.02 0.04" axis="0.1445 0.847 0.5116"/>
        <geom name="limb/25" type="capsule" fromto="0.0 0.0 0.0 -0.17 0.18 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/25" class="mirror_growth_site" pos="-0.1 0.1 -0.14"/>
        <site name="limb/btm/25" class="mirror_growth_site" pos="-0.17 0.18 -0.25"/>
        <site name="limb/btm_pos/25" class="btm_pos_site" pos="-0.2 0.2 -0.28"/>
        <site name="limb/touch/25" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.17 0.18 -0.25" type="capsule"/>
      </body>
      <body name="limb/26" pos="-0.05 -0.05 -0.07">
        <joint name="limbx/26" type="hinge" class="normal_joint" range="0 90" pos="0.03 0.02 0.04" axis="0.8635 -0.1445 -0.4832"/>
        <joint name="limby/26" type="hinge" class="normal_joint" range="0 45" pos="0.03 0.02 0.04" axis="-0.1445 0.847 -0.5116"/>
        <geom name="limb/26" type="capsule" fromto="0.0 0.0 0.0 -0.17 -0.18 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/26" class="mirror_growth_site" pos="-0.1 -0.1 -0.14"/>
        <site name="limb/btm/26" class="mirror_growth_site" pos="-0.17 -0.18 -0.25"/>
        <site name="limb/btm_pos/26" class="btm_pos_site" pos="-0.2 -0.2 -0.28"/>
        <site name="limb/touch/26" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.17 -0.18 -0.25" type="capsule"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limbx/17" gear="200" name="limbx/17"/>
    <motor joint="limbx/27" gear="250" name="limbx/27"/>
    <motor joint="limbx/29" gear="250" name="limbx/29"/>
    <motor joint="limby/29" gear="150" name="limby/29"/>
    <motor joint="limbx/18" gear="200" name="limbx/18"/>
    <motor joint="limbx/28" gear="250" name="limbx/28"/>
    <motor joint="limbx/30" gear="250" name="limbx/30"/>
    <motor joint="limby/30" gear="150" name="limby/30"/>
    <motor joint="limbx/25" gear="300" name="limbx/25"/>
    <motor joint="limby/25" gear="150" name="limby/25"/>
    <motor joint="limbx/26" gear="300" name="limbx/26"/>
    <motor joint="limby/26" gear="150" name="limby/26"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/17" site="limb/touch/17"/>
    <touch name="limb/27" site="limb/touch/27"/>
    <touch name="limb/29" site="limb/touch/29"/>
    <touch name="limb/18" site="limb/touch/18"/>
    <touch name="limb/28" site="limb/touch/28"/>
    <touch name="limb/30" site="limb/touch/30"/>
    <touch name="limb/25" site="limb/touch/25"/>
    <touch name="limb/26" site="limb/touch/26"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact>
    <exclude name="limb/25:limb/26" body1="limb/25" body2="limb/26"/>
  </contact>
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
