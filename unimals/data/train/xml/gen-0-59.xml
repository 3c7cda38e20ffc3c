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
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="600"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/24" pos="0.07 0.07 0.0">
        <joint name="limby/24" type="hinge" class="normal_joint" range="0 45" pos="-0.04 -0.04 0.0" axis="-0.5 0.5 0.7071"/>
        <geom name="limb/24" type="capsule" fromto="0.0 0.0 0.0 0.18 0.18 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/24" class="mirror_growth_site" pos="0.11 0.11 0.0"/>
        <site name="limb/btm/24" class="mirror_growth_site" pos="0.18 0.18 0.0"/>
        <site name="limb/btm_pos/24" class="btm_pos_site" pos="0.21 0.21 0.0"/>
        <site name="limb/touch/24" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 0.18 0.0" type="capsule"/>
        <body name="limb/38" pos="0.13 0.18 0.0">
          <joint name="limbx/38" type="hinge" class="normal_joint" range="-45 0" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
          <geom name="limb/38" type="capsule" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/38" class="mirror_growth_site" pos="-0.25 0.0 0.0"/>
          <site name="limb/btm/38" class="mirror_growth_site" pos="-0.45 0.0 0.0"/>
          <site name="limb/btm_pos/38" class="btm_pos_site" pos="-0.5 0.0 0.0"/>
          <site name="limb/touch/38" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" type="capsule"/>
          <body name="limb/40" pos="-0.45 0.0 -0.05">
            <joint name="limbx/40" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
            <joint name="limby/40" type="hinge" class="normal_joint" range="-60 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/40" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="1000"/>
            <site name="limb/mid/40" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
            <site name="limb/btm/40" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
            <site name="limb/btm_pos/40" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
            <site name="limb/touch/40" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
          </body>
          <body name="limb/43" pos="-0.25 0.0 -0.05">
            <joint name="limby/43" type="hinge" class="normal_joint" range="-60 60" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/43" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
            <site name="limb/mid/43" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
            <site name="limb/btm/43" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
            <site name="limb/btm_pos/43" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
            <site name="limb/touch/43" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/25" pos="0.07 -0.07 0.0">
        <joint name="limby/25" type="hinge" class="normal_joint" range="0 45" pos="-0.04 0.04 0.0" axis="0.5 0.5 -0.7071"/>
        <geom name="limb/25" type="capsule" fromto="0.0 0.0 0.0 0.18 -0.18 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/25" class="mirror_growth_site" pos="0.11 -0.11 0.0"/>
        <site name="limb/btm/25" class="mirror_growth_site" pos="0.18 -0.18 0.0"/>
        <site name="limb/btm_pos/25" class="btm_pos_site" pos="0.21 -0.21 0.0"/>
        <site name="limb/touch/25" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 -0.18 0.0" type="capsule"/>
        <body name="limb/39" pos="0.13 -0.18 0.0">
          <joint name="limbx/39" type="hinge" class="normal_joint" range="-45 0" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
          <geom name="limb/39" type="capsule" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/39" class="mirror_growth_site" pos="-0.25 0.0 0.0"/>
          <site name="limb/btm/39" class="mirror_growth_site" pos="-0.45 0.0 0.0"/>
          <site name="limb/btm_pos/39" class="btm_pos_site" pos="-0.5 0.0 0.0"/>
          <site name="limb/touch/39" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" type="capsule"/>
          <body name="limb/41" pos="-0.45 0.0 -0.05">
            <joint name="limbx/41" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
            <joint name="limby/41" type="hinge" class="normal_joint" range="-60 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/41" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="1000"/>
            <site name="limb/mid/41" class="mirror_growth_site" pos="0.0 0.0 -0.2"/>
            <site name="limb/btm/41" class="mirror_growth_site" pos="0.0 0.0 -0.35"/>
            <site name="limb/btm_pos/41" class="btm_pos_site" pos="0.0 0.0 -0.4"/>
            <site name="limb/touch/41" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" type="capsule"/>
          </body>
          <body name="limb/44" pos="-0.25 0.0 -0.05">
            <joint name="limby/44" type="hinge" class="normal_joint" range="-60 60" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/44" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
            <site name="limb/mid/44" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
            <site name="limb/btm/44" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
            <site name="limb/btm_pos/44" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
            <site name="limb/touch/44" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/42" pos="-0.07 0.0 -0.07">
        <joint name="limbx/42" type="hinge" class="normal_joint" range="0 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
        <joint name="limby/42" type="hinge" class="normal_joint" range="-30 60" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
        <geom name="limb/42" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="1000"/>
        <site name="limb/mid/42" class="growth_site" pos="-0.18 0.0 -0.18"/>
        <site name="limb/btm/42" class="growth_site" pos="-0.32 0.0 -0.32"/>
        <site name="limb/btm_pos/42" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
        <site name="limb/touch/42" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
        <body name="limb/45" pos="-0.37 0.0 -0.32">
          <joint name="limbx/45" type="hinge" class="normal_joint" range="-60 30" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
          <joint name="limby/45" type="hinge" class="normal_joint" range="-60 30" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/45" type="capsule" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/45" class="growth_site" pos="-0.2 0.0 0.0"/>
          <site name="limb/btm/45" class="growth_site" pos="-0.35 0.0 0.0"/>
          <site name="limb/btm_pos/45" class="btm_pos_site" pos="-0.4 0.0 0.0"/>
          <site name="limb/touch/45" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/24" gear="200" name="limby/24"/>
    <motor joint="limbx/38" gear="150" name="limbx/38"/>
    <motor joint="limbx/40" gear="250" name="limbx/40"/>
    <motor joint="limby/40" gear="150" name="limby/40"/>
    <motor joint="limby/43" gear="250" name="limby/43"/>
    <motor joint="limby/25" gear="200" name="limby/25"/>
    <motor joint="limbx/39" gear="150" name="limbx/39"/>
    <motor joint="limbx/41" gear="250" name="limbx/41"/>
    <motor joint="limby/41" gear="150" name="limby/41"/>
    <motor joint="limby/44" gear="250" name="limby/44"/>
    <motor joint="limbx/42" gear="250" name="limbx/42"/>
    <motor joint="limby/42" gear="200" name="limby/42"/>
    <motor joint="limbx/45" gear="250" name="limbx/45"/>
    <motor joint="limby/45" gear="300" name="limby/45"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/24" site="limb/touch/24"/>
    <touch name="limb/38" site="limb/touch/38"/>
    <touch name="limb/40" site="limb/touch/40"/>
    <touch name="limb/43" site="limb/touch/43"/>
    <touch name="limb/25" site="limb/touch/25"/>
    <touch name="limb/39" site="limb/touch/39"/>
    <touch name="limb/41" site="limb/touch/41"/>
    <touch name="limb/44" site="limb/touch/44"/>
    <touch name="limb/42" site="limb/touch/42"/>
    <touch name="limb/45" site="limb/touch/45"/>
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
