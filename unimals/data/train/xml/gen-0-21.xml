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
    <body name="torso/0" pos="0 0 0.77">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="1000"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/0" pos="0.0 0.1 0.0">
        <joint name="limbx/0" type="hinge" class="normal_joint" range="-30 0" pos="0.0 -0.05 0.0" axis="1.0 0.0 0.0"/>
        <geom name="limb/0" type="capsule" fromto="0.0 0.0 0.0 0.0 0.25 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/0" class="mirror_growth_site" pos="0.0 0.15 0.0"/>
        <site name="limb/btm/0" class="mirror_growth_site" pos="0.0 0.25 0.0"/>
        <site name="limb/btm_pos/0" class="btm_pos_site" pos="0.0 0.3 0.0"/>
        <site name="limb/touch/0" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.25 0.0" type="capsule"/>
        <body name="limb/32" pos="0.05 0.15 0.0">
          <joint name="limbx/32" type="hinge" class="normal_joint" range="0 30" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <geom name="limb/32" type="capsule" fromto="0.0 0.0 0.0 0.45 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/32" class="mirror_growth_site" pos="0.25 0.0 0.0"/>
          <site name="limb/btm/32" class="mirror_growth_site" pos="0.45 0.0 0.0"/>
          <site name="limb/btm_pos/32" class="btm_pos_site" pos="0.5 0.0 0.0"/>
          <site name="limb/touch/32" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.45 0.0 0.0" type="capsule"/>
          <body name="limb/39" pos="0.25 0.0 -0.05">
            <joint name="limby/39" type="hinge" class="normal_joint" range="0 90" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/39" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" size="0.05" density="1000"/>
            <site name="limb/mid/39" class="mirror_growth_site" pos="0.0 0.0 -0.15"/>
            <site name="limb/btm/39" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
            <site name="limb/btm_pos/39" class="btm_pos_site" pos="0.0 0.0 -0.3"/>
            <site name="limb/touch/39" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/1" pos="0.0 -0.1 0.0">
        <joint name="limbx/1" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.05 0.0" axis="1.0 0.0 0.0"/>
        <geom name="limb/1" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.25 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/1" class="mirror_growth_site" pos="0.0 -0.15 0.0"/>
        <site name="limb/btm/1" class="mirror_growth_site" pos="0.0 -0.25 0.0"/>
        <site name="limb/btm_pos/1" class="btm_pos_site" pos="0.0 -0.3 0.0"/>
        <site name="limb/touch/1" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.25 0.0" type="capsule"/>
        <body name="limb/33" pos="0.05 -0.15 0.0">
          <joint name="limbx/33" type="hinge" class="normal_joint" range="0 30" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <geom name="limb/33" type="capsule" fromto="0.0 0.0 0.0 0.45 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/33" class="mirror_growth_site" pos="0.25 0.0 0.0"/>
          <site name="limb/btm/33" class="mirror_growth_site" pos="0.45 0.0 0.0"/>
          <site name="limb/btm_pos/33" class="btm_pos_site" pos="0.5 0.0 0.0"/>
          <site name="limb/touch/33" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.45 0.0 0.0" type="capsule"/>
          <body name="limb/40" pos="0.25 0.0 -0.05">
            <joint name="limby/40" type="hinge" class="normal_joint" range="0 90" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/40" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" size="0.05" density="1000"/>
            <site name="limb/mid/40" class="mirror_growth_site" pos="0.0 0.0 -0.15"/>
            <site name="limb/btm/40" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
            <site name="limb/btm_pos/40" class="btm_pos_site" pos="0.0 0.0 -0.3"/>
            <site name="limb/touch/40" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/34" pos="-0.07 0.0 -0.07">
        <joint name="limbx/34" type="hinge" class="normal_joint" range="-45 45" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
        <joint name="limby/34" type="hinge" class="normal_joint" range="-45 45" pos="0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
        <geom name="limb/34" type="capsule" fromto="0.0 0.0 0.0 -0.25 0.0 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/34" class="growth_site" pos="-0.14 0.0 -0.14"/>
        <site name="limb/btm/34" class="growth_site" pos="-0.25 0.0 -0.25"/>
        <site name="limb/btm_pos/34" class="btm_pos_site" pos="-0.28 0.0 -0.28"/>
        <site name="limb/touch/34" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.25 0.0 -0.25" type="capsule"/>
        <body name="limb/37" pos="-0.25 0.04 -0.29">
          <joint name="limbx/37" type="hinge" class="normal_joint" range="0 45" pos="0.0 -0.04 0.04" axis="1.0 0.0 0.0"/>
          <joint name="limby/37" type="hinge" class="normal_joint" range="0 45" pos="0.0 -0.04 0.04" axis="0.0 0.7071 0.7071"/>
          <geom name="limb/37" type="capsule" fromto="0.0 0.0 0.0 0.0 0.18 -0.18" size="0.05" density="1000"/>
          <site name="limb/mid/37" class="mirror_growth_site" pos="0.0 0.11 -0.11"/>
          <site name="limb/btm/37" class="mirror_growth_site" pos="0.0 0.18 -0.18"/>
          <site name="limb/btm_pos/37" class="btm_pos_site" pos="0.0 0.21 -0.21"/>
          <site name="limb/touch/37" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.18 -0.18" type="capsule"/>
        </body>
        <body name="limb/38" pos="-0.25 -0.04 -0.29">
          <joint name="limbx/38" type="hinge" class="normal_joint" range="0 45" pos="0.0 0.04 0.04" axis="1.0 0.0 0.0"/>
          <joint name="limby/38" type="hinge" class="normal_joint" range="0 45" pos="0.0 0.04 0.04" axis="0.0 0.7071 -0.7071"/>
          <geom name="limb/38" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.18 -0.18" size="0.05" density="1000"/>
          <site name="limb/mid/38" class="mirror_growth_site" pos="0.0 -0.11 -0.11"/>
          <site name="limb/btm/38" class="mirror_growth_site" pos="0.0 -0.18 -0.18"/>
          <site name="limb/btm_pos/38" class="btm_pos_site" pos="0.0 -0.21 -0.21"/>
          <site name="limb/touch/38" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.18 -0.18" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limbx/0" gear="150" name="limbx/0"/>
    <motor joint="limbx/32" gear="250" name="limbx/32"/>
    <motor joint="limby/39" gear="250" name="limby/39"/>
    <motor joint="limbx/1" gear="150" name="limbx/1"/>
    <motor joint="limbx/33" gear="250" name="limbx/33"/>
    <motor joint="limby/40" gear="250" name="limby/40"/>
    <motor joint="limbx/34" gear="150" name="limbx/34"/>
    <motor joint="limby/34" gear="200" name="limby/34"/>
    <motor joint="limbx/37" gear="250" name="limbx/37"/>
    <motor joint="limby/37" gear="250" name="limby/37"/>
    <motor joint="limbx/38" gear="250" name="limbx/38"/>
    <motor joint="limby/38" gear="250" name="limby/38"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/0" site="limb/touch/0"/>
    <touch name="limb/32" site="limb/touch/32"/>
    <touch name="limb/39" site="limb/touch/39"/>
    <touch name="limb/1" site="limb/touch/1"/>
    <touch name="limb/33" site="limb/touch/33"/>
    <touch name="limb/40" site="limb/touch/40"/>
    <touch name="limb/34" site="limb/touch/34"/>
    <touch name="limb/37" site="limb/touch/37"/>
    <touch name="limb/38" site="limb/touch/38"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact>
    <exclude name="limb/37:limb/38" body1="limb/37" body2="limb/38"/>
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
