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
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="800"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/vertical/0" class="torso_growth_site" pos="0 0 -0.1"/>
      <body name="limb/18" pos="0.05 0.05 -0.07">
        <joint name="limby/18" type="hinge" class="normal_joint" range="0 90" pos="-0.02 -0.03 0.04" axis="-0.1445 0.8635 0.4832"/>
        <geom name="limb/18" type="capsule" fromto="0.0 0.0 0.0 0.18 0.17 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/18" class="mirror_growth_site" pos="0.1 0.1 -0.14"/>
        <site name="limb/btm/18" class="mirror_growth_site" pos="0.18 0.17 -0.25"/>
        <site name="limb/btm_pos/18" class="btm_pos_site" pos="0.2 0.2 -0.28"/>
        <site name="limb/touch/18" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 0.17 -0.25" type="capsule"/>
        <body name="limb/35" pos="0.15 0.1 -0.14">
          <joint name="limbx/35" type="hinge" class="normal_joint" range="-60 0" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <joint name="limby/35" type="hinge" class="normal_joint" range="-60 60" pos="-0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/35" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/35" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
          <site name="limb/btm/35" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
          <site name="limb/btm_pos/35" class="btm_pos_site" pos="0.4 0.0 0.0"/>
          <site name="limb/touch/35" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
        </body>
      </body>
      <body name="limb/19" pos="0.05 -0.05 -0.07">
        <joint name="limby/19" type="hinge" class="normal_joint" range="0 90" pos="-0.02 0.03 0.04" axis="0.1445 0.8635 -0.4832"/>
        <geom name="limb/19" type="capsule" fromto="0.0 0.0 0.0 0.18 -0.17 -0.25" size="0.05" density="1000"/>
        <site name="limb/mid/19" class="mirror_growth_site" pos="0.1 -0.1 -0.14"/>
        <site name="limb/btm/19" class="mirror_growth_site" pos="0.18 -0.17 -0.25"/>
        <site name="limb/btm_pos/19" class="btm_pos_site" pos="0.2 -0.2 -0.28"/>
        <site name="limb/touch/19" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.18 -0.17 -0.25" type="capsule"/>
        <body name="limb/36" pos="0.15 -0.1 -0.14">
          <joint name="limbx/36" type="hinge" class="normal_joint" range="-60 0" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
          <joint name="limby/36" type="hinge" class="normal_joint" range="-60 60" pos="-0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/36" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="1000"/>
          <site name="limb/mid/36" class="mirror_growth_site" pos="0.2 0.0 0.0"/>
          <site name="limb/btm/36" class="mirror_growth_site" pos="0.35 0.0 0.0"/>
          <site name="limb/btm_pos/36" class="btm_pos_site" pos="0.4 0.0 0.0"/>
          <site name="limb/touch/36" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.35 0.0 0.0" type="capsule"/>
        </body>
      </body>
      <body name="limb/33" pos="-0.07 0.07 0.0">
        <joint name="limbx/33" type="hinge" class="normal_joint" range="0 60" pos="0.04 -0.04 0.0" axis="0.5 0.5 -0.7071"/>
        <joint name="limby/33" type="hinge" class="normal_joint" range="-60 0" pos="0.04 -0.04 0.0" axis="0.5 0.5 0.7071"/>
        <geom name="limb/33" type="capsule" fromto="0.0 0.0 0.0 -0.25 0.25 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/33" class="mirror_growth_site" pos="-0.14 0.14 0.0"/>
        <site name="limb/btm/33" class="mirror_growth_site" pos="-0.25 0.25 0.0"/>
        <site name="limb/btm_pos/33" class="btm_pos_site" pos="-0.28 0.28 0.0"/>
        <site name="limb/touch/33" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.25 0.25 0.0" type="capsule"/>
        <body name="limb/37" pos="-0.25 0.25 -0.05">
          <joint name="limbx/37" type="hinge" class="normal_joint" range="-30 30" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
          <joint name="limby/37" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/37" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
          <site name="limb/mid/37" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
          <site name="limb/btm/37" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
          <site name="limb/btm_pos/37" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
          <site name="limb/touch/37" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
        </body>
      </body>
      <body name="limb/34" pos="-0.07 -0.07 0.0">
        <joint name="limbx/34" type="hinge" class="normal_joint" range="0 60" pos="0.04 0.04 0.0" axis="0.5 -0.5 -0.7071"/>
        <joint name="limby/34" type="hinge" class="normal_joint" range="-60 0" pos="0.04 0.04 0.0" axis="-0.5 0.5 -0.7071"/>
        <geom name="limb/34" type="capsule" fromto="0.0 0.0 0.0 -0.25 -0.25 0.0" size="0.05" density="1000"/>
        <site name="limb/mid/34" class="mirror_growth_site" pos="-0.14 -0.14 0.0"/>
        <site name="limb/btm/34" class="mirror_growth_site" pos="-0.25 -0.25 0.0"/>
        <site name="limb/btm_pos/34" class="btm_pos_site" pos="-0.28 -0.28 0.0"/>
        <site name="limb/touch/34" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.25 -0.25 0.0" type="capsule"/>
        <body name="limb/38" pos="-0.25 -0.25 -0.05">
          <joint name="limbx/38" type="hinge" class="normal_joint" range="-30 30" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
          <joint name="limby/38" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/38" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" size="0.05" density="1000"/>
          <site name="limb/mid/38" class="mirror_growth_site" pos="0.0 0.0 -0.25"/>
          <site name="limb/btm/38" class="mirror_growth_site" pos="0.0 0.0 -0.45"/>
          <site name="limb/btm_pos/38" class="btm_pos_site" pos="0.0 0.0 -0.5"/>
          <site name="limb/touch/38" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.0 -0.45" type="capsule"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/18" gear="200" name="limby/18"/>
    <motor joint="limbx/35" gear="300" name="limbx/35"/>
    <motor joint="limby/35" gear="300" name="limby/35"/>
    <motor joint="limby/19" gear="200" name="limby/19"/>
    <motor joint="limbx/36" gear="300" name="limbx/36"/>
    <motor joint="limby/36" gear="300" name="limby/36"/>
    <motor joint="limbx/33" gear="200" name="limbx/33"/>
    <motor joint="limby/33" gear="250" name="limby/33"/>
    <motor joint="limbx/37" gear="150" name="limbx/37"/>
    <motor joint="limby/37" gear="150" name="limby/37"/>
    <motor joint="limbx/34" gear="200" name="limbx/34"/>
    <motor joint="limby/34" gear="250" name="limby/34"/>
    <motor joint="limbx/38" gear="150" name="limbx/38"/>
    <motor joint="limby/38" gear="150" name="limby/38"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/18" site="limb/touch/18"/>
    <touch name="limb/35" site="limb/touch/35"/>
    <touch name="limb/19" site="limb/touch/19"/>
    <touch name="limb/36" site="limb/touch/36"/>
    <touch name="limb/33" site="limb/touch/33"/>
    <touch name="limb/37" site="limb/touch/37"/>
    <touch name="limb/34" site="limb/touch/34"/>
    <touch name="limb/38" site="limb/touch/38"/>
  </sensor>
  <!-- height-field assets (none) -->
  <asset/>
  <!-- self-contacts excluded: limbs touching at rest -->
  <contact>
    <exclude name="limb/18:limb/19" body1="limb/18" body2="limb/19"/>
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
