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
    <body name="torso/0" pos="0 0 0.8">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="1000"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/0" pos="0.0 0.0 -0.1">
        <joint name="limby/0" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
        <geom name="limb/0" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="900"/>
        <site name="limb/mid/0" class="growth_site" pos="0.0 0.0 -0.25"/>
        <site name="limb/btm/0" class="growth_site" pos="0.0 0.0 -0.45"/>
        <site name="limb/btm_pos/0" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
        <site name="limb/touch/0" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
        <body name="limb/22" pos="-0.05 0.0 -0.45">
          <joint name="limby/22" type="hinge" class="normal_joint" range="-90 0" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/22" type="capsule" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" size="0.05" density="900"/>
          <site name="limb/mid/22" class="growth_site" pos="-0.2 0.0 0.0"/>
          <site name="limb/btm/22" class="growth_site" pos="-0.35 0.0 0.0"/>
          <site name="limb/btm_pos/22" class="btm_pos_site" pos="-0.4 0.0 0.0"/>
          <site name="limb/touch/22" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" type="capsule"/>
        </body>
        <body name="limb/30" pos="0.04 0.0 -0.29">
          <joint name="limby/30" type="hinge" class="normal_joint" range="-90 0" pos="-0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
          <geom name="limb/30" type="capsule" fromto="0.0 0.0 0.0 0.18 0.0 -0.18" size="0.05" density="900"/>
          <site name="limb/mid/30" class="growth_site" pos="0.11 0.0 -0.11"/>
          <site name="limb/btm/30" class="growth_site" pos="0.18 0.0 -0.18"/>
          <site name="limb/btm_pos/30" class="btm_pos_site" pos="0.21 0.0 -0.21"/>
          <site name="limb/touch/30" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 0.0 -0.18" type="capsule"/>
          <body name="limb/36" pos="0.22 0.04 -0.18">
            <joint name="limbx/36" type="hinge" class="normal_joint" range="0 30" pos="-0.04 -0.04 0.0" axis="0.5 -0.5 0.7071"/>
            <geom name="limb/36" type="capsule" fromto="0.0 0.0 0.0 0.25 0.25 0.0" size="0.05" density="900"/>
            <site name="limb/mid/36" class="mirror_growth_site" pos="0.14 0.14 0.0"/>
            <site name="limb/btm/36" class="mirror_growth_site" pos="0.25 0.25 0.0"/>
            <site name="limb/btm_pos/36" class="btm_pos_site" pos="0.28 0.28 0.0"/>
            <site name="limb/touch/36" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.25 0.25 0.0" type="capsule"/>
          </body>
          <body name="limb/37" pos="0.22 -0.04 -0.18">
            <joint name="limbx/37" type="hinge" class="normal_joint" range="0 30" pos="-0.04 0.04 0.0" axis="0.5 0.5 0.7071"/>
            <geom name="limb/37" type="capsule" fromto="0.0 0.0 0.0 0.25 -0.25 0.0" size="0.05" density="900"/>
            <site name="limb/mid/37" class="mirror_growth_site" pos="0.14 -0.14 0.0"/>
            <site name="limb/btm/37" class="mirror_growth_site" pos="0.25 -0.25 0.0"/>
            <site name="limb/btm_pos/37" class="btm_pos_site" pos="0.28 -0.28 0.0"/>
            <site name="limb/touch/37" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.25 -0.25 0.0" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/34" pos="-0.07 0.07 0.0">
        <joint name="limbx/34" type="hinge" class="normal_joint" range="-90 0" pos="0.04 -0.04 0.0" axis="0.5 0.5 -0.7071"/>
        <geom name="limb/34" type="capsule" fromto="0.0 0.0 0.0 -0.25 0.25 0.0" size="0.05" density="900"/>
        <site name="limb/mid/34" class="mirror_growth_site" pos="-0.14 0.14 0.0"/>
        <site name="limb/btm/34" class="mirror_growth_site" pos="-0.25 0.25 0.0"/>
        <site name="limb/btm_pos/34" class="btm_pos_site" pos="-0.28 0.28 0.0"/>
        <site name="limb/touch/34" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.25 0.25 0.0" type="capsule"/>
        <body name="limb/38" pos="-0.14 0.14 -0.05">
          <joint name="limby/38" type="hinge" class="normal_joint" range="0 45" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/38" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
          <site name="limb/mid/38" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
          <site name="limb/btm/38" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
          <site name="limb/btm_pos/38" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
          <site name="limb/touch/38" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
        </body>
      </body>
      <body name="limb/35" pos="-0.07 -0.07 0.0">
        <joint name="limbx/35" type="hinge" class="normal_joint" range="-90 0" pos="0.04 0.04 0.0" axis="0.5 -0.5 -0.7071"/>
        <geom name="limb/35" type="capsule" fromto="0.0 0.0 0.0 -0.25 -0.25 0.0" size="0.05" density="900"/>
        <site name="limb/mid/35" class="mirror_growth_site" pos="-0.14 -0.14 0.0"/>
        <site name="limb/btm/35" class="mirror_growth_site" pos="-0.25 -0.25 0.0"/>
        <site name="limb/btm_pos/35" class="btm_pos_site" pos="-0.28 -0.28 0.0"/>
        <site name="limb/touch/35" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.25 -0.25 0.0" type="capsule"/>
        <body name="limb/39" pos="-0.14 -0.14 -0.05">
          <joint name="limby/39" type="hinge" class="normal_joint" range="0 45" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/39" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
          <site name="limb/mid/39" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
          <site name="limb/btm/39" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
          <site name="limb/btm_pos/39" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
          <site name="limb/touch/39" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/0" gear="200" name="limby/0"/>
    <motor joint="limby/22" gear="200" name="limby/22"/>
    <motor joint="limby/30" gear="150" name="limby/30"/>
    <motor joint="limbx/36" gear="200" name="limbx/36"/>
    <motor joint="limbx/37" gear="200" name="limbx/37"/>
    <motor joint="limbx/34" gear="150" name="limbx/34"/>
    <motor joint="limby/38" gear="150" name="limby/38"/>
    <motor joint="limbx/35" gear="150" name="limbx/35"/>
    <motor joint="limby/39" gear="150" name="limby/39"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/0" site="limb/touch/0"/>
    <touch name="limb/22" site="limb/touch/22"/>
    <touch name="limb/30" site="limb/touch/30"/>
    <touch name="limb/36" site="limb/touch/36"/>
    <touch name="limb/37" site="limb/touch/37"/>
    <touch name="limb/34" site="limb/touch/34"/>
    <touch name="limb/38" site="limb/touch/38"/>
    <touch name="limb/35" site="limb/touch/35"/>
    <touch name="limb/39" site="limb/touch/39"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact>
    <exclude name="limb/36:limb/37" body1="limb/36" body2="limb/37"/>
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
