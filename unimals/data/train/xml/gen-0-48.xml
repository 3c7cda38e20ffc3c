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
      <geom name="torso/0" type="sphere" size="0.1" condim="3" density="800"/>
      <camera name="side" pos="0 -7 2" xyaxes="1 0 0 0 1 2" mode="trackcom"/>
      <site name="torso/0" class="growth_site" pos="0 0 0"/>
      <site name="torso/btm_pos/0" class="btm_pos_site" pos="0 0 -0.1"/>
      <site name="torso/touch/0" class="touch_site" size="0.11"/>
      <site name="torso/horizontal_y/0" class="torso_growth_site" pos="-0.1 0 0"/>
      <body name="limb/84" pos="0.0 0.1 0.0">
        <joint name="limby/84" type="hinge" class="normal_joint" range="-60 30" pos="0.0 -0.05 0.0" axis="0.0 0.0 1.0"/>
        <geom name="limb/84" type="capsule" fromto="0.0 0.0 0.0 0.0 0.35 0.0" size="0.05" density="900"/>
        <site name="limb/mid/84" class="mirror_growth_site" pos="0.0 0.2 0.0"/>
        <site name="limb/btm/84" class="mirror_growth_site" pos="0.0 0.35 0.0"/>
        <site name="limb/btm_pos/84" class="btm_pos_site" pos="0.0 0.4 0.0"/>
        <site name="limb/touch/84" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 0.35 0.0" type="capsule"/>
        <body name="limb/92" pos="0.04 0.2 -0.04">
          <joint name="limbx/92" type="hinge" class="normal_joint" range="0 90" pos="-0.04 0.0 0.04" axis="0.7071 0.0 0.7071"/>
          <joint name="limby/92" type="hinge" class="normal_joint" range="-60 0" pos="-0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
          <geom name="limb/92" type="capsule" fromto="0.0 0.0 0.0 0.25 0.0 -0.25" size="0.05" density="900"/>
          <site name="limb/mid/92" class="mirror_growth_site" pos="0.14 0.0 -0.14"/>
          <site name="limb/btm/92" class="mirror_growth_site" pos="0.25 0.0 -0.25"/>
          <site name="limb/btm_pos/92" class="btm_pos_site" pos="0.28 0.0 -0.28"/>
          <site name="limb/touch/92" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.25 0.0 -0.25" type="capsule"/>
        </body>
        <body name="limb/96" pos="-0.05 0.35 0.0">
          <joint name="limby/96" type="hinge" class="normal_joint" range="0 90" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/96" type="capsule" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" size="0.05" density="900"/>
          <site name="limb/mid/96" class="mirror_growth_site" pos="-0.25 0.0 0.0"/>
          <site name="limb/btm/96" class="mirror_growth_site" pos="-0.45 0.0 0.0"/>
          <site name="limb/btm_pos/96" class="btm_pos_site" pos="-0.5 0.0 0.0"/>
          <site name="limb/touch/96" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" type="capsule"/>
          <body name="limb/99" pos="-0.29 0.0 -0.04">
            <joint name="limbx/99" type="hinge" class="normal_joint" range="0 60" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
            <geom name="limb/99" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/99" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
            <site name="limb/btm/99" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/99" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
            <site name="limb/touch/99" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/85" pos="0.0 -0.1 0.0">
        <joint name="limby/85" type="hinge" class="normal_joint" range="-60 30" pos="0.0 0.05 0.0" axis="0.0 0.0 -1.0"/>
        <geom name="limb/85" type="capsule" fromto="0.0 0.0 0.0 0.0 -0.35 0.0" size="0.05" density="900"/>
        <site name="limb/mid/85" class="mirror_growth_site" pos="0.0 -0.2 0.0"/>
        <site name="limb/btm/85" class="mirror_growth_site" pos="0.0 -0.35 0.0"/>
        <site name="limb/btm_pos/85" class="btm_pos_site" pos="0.0 -0.4 0.0"/>
        <site name="limb/touch/85" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.0 -0.35 0.0" type="capsule"/>
        <body name="limb/93" pos="0.04 -0.2 -0.04">
          <joint name="limbx/93" type="hinge" class="normal_joint" range="0 90" pos="-0.04 0.0 0.04" axis="0.7071 0.0 0.7071"/>
          <joint name="limby/93" type="hinge" class="normal_joint" range="-60 0" pos="-0.04 0.0 0.04" axis="0.0 1.0 0.0"/>
          <geom name="limb/93" type="capsule" fromto="0.0 0.0 0.0 0.25 0.0 -0.25" size="0.05" density="900"/>
          <site name="limb/mid/93" class="mirror_growth_site" pos="0.14 0.0 -0.14"/>
          <site name="limb/btm/93" class="mirror_growth_site" pos="0.25 0.0 -0.25"/>
          <site name="limb/btm_pos/93" class="btm_pos_site" pos="0.28 0.0 -0.28"/>
          <site name="limb/touch/93" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 0.25 0.0 -0.25" type="capsule"/>
        </body>
        <body name="limb/97" pos="-0.05 -0.35 0.0">
          <joint name="limby/97" type="hinge" class="normal_joint" range="0 90" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
          <geom name="limb/97" type="capsule" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" size="0.05" density="900"/>
          <site name="limb/mid/97" class="mirror_growth_site" pos="-0.25 0.0 0.0"/>
          <site name="limb/btm/97" class="mirror_growth_site" pos="-0.45 0.0 0.0"/>
          <site name="limb/btm_pos/97" class="btm_pos_site" pos="-0.5 0.0 0.0"/>
          <site name="limb/touch/97" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.45 0.0 0.0" type="capsule"/>
          <body name="limb/100" pos="-0.29 0.0 -0.04">
            <joint name="limbx/100" type="hinge" class="normal_joint" range="0 60" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
            <geom name="limb/100" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
            <site name="limb/mid/100" class="mirror_growth_site" pos="-0.18 0.0 -0.18"/>
            <site name="limb/btm/100" class="mirror_growth_site" pos="-0.32 0.0 -0.32"/>
            <site name="limb/btm_pos/100" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
            <site name="limb/touch/100" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
          </body>
        </body>
      </body>
      <body name="limb/98" pos="-0.07 0.0 -0.07">
        <joint name="limbx/98" type="hinge" class="normal_joint" range="0 90" pos="0.04 0.0 0.04" axis="0.7071 0.0 -0.7071"/>
        <geom name="limb/98" type="capsule" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" size="0.05" density="900"/>
        <site name="limb/mid/98" class="growth_site" pos="-0.18 0.0 -0.18"/>
        <site name="limb/btm/98" class="growth_site" pos="-0.32 0.0 -0.32"/>
        <site name="limb/btm_pos/98" class="btm_pos_site" pos="-0.35 0.0 -0.35"/>
        <site name="limb/touch/98" class="touch_site" size="0.06" fromto="0.0 0.0 0.0 -0.32 0.0 -0.32" type="capsule"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/84" gear="150" name="limby/84"/>
    <motor joint="limbx/92" gear="150" name="limbx/92"/>
    <motor joint="limby/92" gear="250" name="limby/92"/>
    <motor joint="limby/96" gear="150" name="limby/96"/>
    <motor joint="limbx/99" gear="300" name="limbx/99"/>
    <motor joint="limby/85" gear="150" name="limby/85"/>
    <motor joint="limbx/93" gear="150" name="limbx/93"/>
    <motor joint="limby/93" gear="250" name="limby/93"/>
    <motor joint="limby/97" gear="150" name="limby/97"/>
    <motor joint="limbx/100" gear="300" name="limbx/100"/>
    <motor joint="limbx/98" gear="150" name="limbx/98"/>
  </actuator>
  <sensor>
    <accelerometer name="torso_accel" site="root"/>
    <gyro name="torso_gyro" site="root"/>
    <velocimeter name="torso_vel" site="root"/>
    <subtreeangmom name="unimal_am" body="torso/0"/>
    <touch name="torso/0" site="torso/touch/0"/>
    <touch name="limb/84" site="limb/touch/84"/>
    <touch name="limb/92" site="limb/touch/92"/>
    <touch name="limb/96" site="limb/touch/96"/>
    <touch name="limb/99" site="limb/touch/99"/>
    <touch name="limb/85" site="limb/touch/85"/>
    <touch name="limb/93" site="limb/touch/93"/>
    <touch name="limb/97" site="limb/touch/97"/>
    <touch name="limb/100" site="limb/touch/100"/>
    <touch name="limb/98" site="limb/touch/98"/>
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
