<mujoco model="unimal">
  <compiler angle="degree"/>
  <option timestep=".005"><flag filterparent="disable"/></option>
  <default>
    <motor ctrlrange="-1 1" ctrllimited="true"/>
    <default class="normal_joint">
      <joint type="hinge" damping="1" stiffness="1" armature="1" limited="true" range="-120 120" solimplimit="0 0.99 0.01"/>
    </default>
    <default class="free"><joint limited="false" damping="0" armature="0" stiffness="0"/></default>
    <geom type="capsule" condim="3" friction="0.7 0.1 0.1"/>
  </default>
  <worldbody>
    <body name="torso/0" pos="0 0 0.6">
      <joint name="root" type="free" class="free"/>
      <geom name="torso/0" type="sphere" size="0.1" density="800"/>
      <body name="limb/0" pos="0.0 0.07 -0.07">
        <joint name="limby/0" type="hinge" class="normal_joint" range="-45 45" pos="0.0 -0.035 0.035" axis="0.0 1.0 0.0"/>
        <geom name="limb/0" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="1000"/>
      </body>
      <body name="limb/1" pos="0.0 -0.07 -0.07">
        <joint name="limby/1" type="hinge" class="normal_joint" range="-45 45" pos="0.0 0.035 0.035" axis="0.0 1.0 0.0"/>
        <geom name="limb/1" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="1000"/>
      </body>
      <body name="limb/2" pos="-0.1 0.0 0.0">
        <joint name="limbx/2" type="hinge" class="normal_joint" range="-30 30" pos="0.05 0.0 0.0" axis="0.0 0.0 -1.0"/>
        <joint name="limby/2" type="hinge" class="normal_joint" range="-60 0" pos="0.05 0.0 0.0" axis="0.0 1.0 0.0"/>
        <geom name="limb/2" type="capsule" fromto="0.0 0.0 0.0 -0.25 0.0 0.0" size="0.05" density="600"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limby/0" gear="150" name="limby/0"/>
    <motor joint="limby/1" gear="150" name="limby/1"/>
    <motor joint="limbx/2" gear="200" name="limbx/2"/>
    <motor joint="limby/2" gear="250" name="limby/2"/>
  </actuator>
  <contact><exclude name="limb/0:limb/1" body1="limb/0" body2="limb/1"/></contact>
</mujoco>
