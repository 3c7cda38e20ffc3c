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
    <body name="torso/0" pos="0 0 0.87">
      <joint name="root" type="free" class="free"/>
      <site name="root" class="imu_vel"/>
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="500"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/vertical/0" class="torso_growth_site" pos="0 0 -0.1"/>
      <body name="limb/1" pos="-0.1 0.0 0.0">
        <joint name="limbx/1" type="hinge" class="normal_joint" range="-60 0" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
        <joint name="limby/1" type="hinge" class="normal_joint" range="-60 60" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
        <geom name="limb/1" type="capsule" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/1" class="growth_site" pos="-0.2 0.0 0.0"/>
        <site name="limb/btm/1" class="growth_site" pos="-0.35 0.0 0.0"/>
        <site name="limb/btm_pos/1" class="btm_pos_site" pos="-0.4 0.0 0.0"/>
        <site name="limb/touch/1" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.35 0.0 0.0" type="capsule"/>
        <body name="limb/2" pos="-0.16 0.04 0.0">
          <joint name="limbx/2" type="hinge" class="normal_joint" range="-30 30" pos="-0.04 -0.04 0.0" axis="0.5 -0.5 0.7071"/>
          <geom name="limb/2" type="capsule" fromto="0.0 0.0 0.0 0.18 0.18 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/2" class="mirror_growth_site" pos="0.11 0.11 0.0"/>
          <site name="limb/btm/2" class="mirror_growth_site" pos="0.18 0.18 0.0"/>
          <site name="limb/btm_pos/2" class="btm_pos_site" pos="0.21 0.21 0.0"/>
          <site name="limb/touch/2" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 0.18 0.0" type="capsule"/>
          <body name="limb/7" pos="0.23 0.18 0.0">
            <joint name="limby/7" type="hinge" class="normal_joint" range="-30 30" pos="-0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
            <geom name="limb/7" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="1000"/>
            <site name="limb/mid/7" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
            <site name="limb/btm/7" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
            <site name="limb/btm_pos/7" class="btm_pos_site" pos="0.4 0.0 0.0"/>
            <site name="limb/touch/7" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
            <body name="limb/9" pos="0.35 0.0 -0.05">
              <joint name="limbx/9" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
              <geom name="limb/9" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
              <site name="limb/mid/9" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
              <site name="limb/btm/9" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
              <site name="limb/btm_pos/9" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
              <site name="limb/touch/9" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
            </body>
          </body>
        </body>
        <body name="limb/3" pos="-0.16 -0.04 0.0">
          <joint name="limbx/3" type="hinge" class="normal_joint" range="-30 30" pos="-0.04 0.04 0.0" axis="0.5 0.5 0.7071"/>
          <geom name="limb/3" type="capsule" fromto="0.0 0.0 0.0 0.18 -0.18 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/3" class="mirror_growth_site" pos="0.11 -0.11 0.0"/>
          <site name="limb/btm/3" class="mirror_growth_site" pos="0.18 -0.18 0.0"/>
          <site name="limb/btm_pos/3" class="btm_pos_site" pos="0.21 -0.21 0.0"/>
          <site name="limb/touch/3" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 -0.18 0.0" type="capsule"/>
          <body name="limb/8" pos="0.23 -0.18 0.0">
            <joint name="limby/8" type="hinge" class="normal_joint" range="-30 30" pos="-0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
            <geom name="limb/8" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="1000"/>
            <site name="limb/mid/8" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
            <site name="limb/btm/8" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
            <site name="limb/btm_pos/8" class="btm_pos_site" pos="0.4 0.0 0.0"/>
            <site name="limb/touch/8" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
            <body name="limb/10" pos="0.35 0.0 -0.05">
              <joint name="limbx/10" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
              <geom name="limb/10" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
              <site name="limb/mid/10" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
              <site name="limb/btm/10" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
              <site name="limb/btm_pos/10" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
              <site name="limb/touch/10" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
            </body>
          </body>
        </body>
      </body>
      <body name="limb/4" pos="0.0 0.0 -0.1">
        <joint name="limby/4" type="hinge" class="normal_joint" range="-60 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
        <geom name="limb/4" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/4" class="growth_site" pos="0.0 0.0 -0.15"/>
        <site name="limb/btm/4" class="growth_site" pos="0.0 0.0 -0.25"/>
        <site name="limb/btm_pos/4" class="btm_pos_site" pos="0.0 0.0 -0.3"/>
        <site name="limb/touch/4" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" type="capsule"/>
        <body name="limb/5" pos="-0.03 0.03 -0.29">
          <joint name="limby/5" type="hinge" class="normal_joint" range="-45 0" pos="0.03 -0.02 0.04" axis="0.1445 0.847 0.5116"/>
          <geom name="limb/5" type="capsule" fromto="0.0 0.0 0.0 -0.17 0.18 -0.25" size="0.05" density="1000"/>
          <site name="limb/mid/5" class="mirror_growth_site" pos="-0.1 0.1 -0.14"/>
          <site name="limb/btm/5" class="mirror_growth_site" pos="-0.17 0.18 -0.25"/>
          <site name="limb/btm_pos/5" class="btm_pos_site" pos="-0.2 0.2 -0.28"/>
          <site name="limb/touch/5" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.17 0.18 -0.25" type="capsule"/>
        </body>
        <body name="limb/6" pos="-0.03 -0.03 -0.29">
          <joint name="limby/6" type="hinge" class="normal_joint" range="-45 0" pos="0.03 0.02 0.04" axis="-0.1445 0.847 -0.5116"/>
          <geom name="limb/6" type="capsule" fromto="0.0 0.0 0.0 -0.17 -0.18 -0.25" size="0.05" density="1000"/>
          <site name="limb/mid/6" class="mirror_growth_site" pos="-0.1 -0.1 -0.14"/>
          <site name="limb/btm/6" class="mirror_growth_site" pos="-0.17 -0.18 -0.25"/>
          <site name="limb/btm_pos/6" class="btm_pos_site" pos="-0.2 -0.2 -0.28"/>
          <site name="limb/touch/6" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.17 -0.18 -0.25" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limbx/1" gear="150" name="limbx/1"/>
    <motor joint="limby/1" gear="150" name="limby/1"/>
    <motor joint="limbx/2" gear="150" name="limbx/2"/>
    <motor joint="limby/7" gear="300" name="limby/7"/>
    <motor joint="limbx/9" gear="200" name="limbx/9"/>
    <motor joint="limbx/3" gear="150" name="limbx/3"/>
    <motor joint="limby/8" gear="300" name="limby/8"/>
    <motor joint="limbx/10" gear="200" name="limbx/10"/>
    <motor joint="limby/4" gear="200" name="limby/4"/>
    <motor joint="limby/5" gear="300" name="limby/5"/>
    <motor joint="limby/6" gear="300" name="limby/6"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/1" site="limb/touch/1"/>
    <touch name="limb/2" site="limb/touch/2"/>
    <touch name="limb/7" site="limb/touch/7"/>
    <touch name="limb/9" site="limb/touch/9"/>
    <touch name="limb/3" site="limb/touch/3"/>
    <touch name="limb/8" site="limb/touch/8"/>
    <touch name="limb/10" site="limb/touch/10"/>
    <touch name="limb/4" site="limb/touch/4"/>
    <touch name="limb/5" site="limb/touch/5"/>
    <touch name="limb/6" site="limb/touch/6"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact>
    <exclude name="limb/2:limb/3" body1="limb/2" body2="limb/3"/>
    <exclude name="limb/5:limb/6" body1="limb/5" body2="limb/6"/>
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
