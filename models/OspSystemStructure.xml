<?xml version="1.0" encoding="utf-8"?>
<!--
  OSP co-simulation system: the gust generator drives the damaged composite plate.
  Run with libcosim (libcosimpy: CosimExecution.from_osp_config_file("OspSystemStructure.xml"))
  from this folder after `python build_fmu.py`. The same system as AerodamageGustPlate.ssp
  (written by build_fmu.py; keep the values in step with SYSTEM_COMPONENTS there).
  The plate runs the paper's cantilever case at lambda_bar = 18 (its start values) with its
  built-in paper gust off; the gust generator makes that gust instead: G_A = 0.004 sin(120 t)
  as a downwash angle, w_g = 0.004 U sin(120 t), U = 498.4886 m/s the preset's flow speed at
  lambda_bar = 18 (U = sqrt(2 q / rho_inf), rho_inf = (mu/M) M rho h / a). No Dryden
  turbulence (sigma_w = 0): the gust is 0 at t = 0, so importers that start connections at 0
  (fmpy.ssp) run the same system as those that pass the initial outputs (libcosim, Ecos);
  set sigma_w > 0 for turbulence at the same airspeed.
-->
<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">
  <StartTime>0.0</StartTime>
  <BaseStepSize>0.005</BaseStepSize>
  <Algorithm>fixedStep</Algorithm>
  <Simulators>
    <Simulator name="gust" source="AerodamageGustGenerator.fmu" stepSize="0.005">
      <InitialValues>
        <InitialValue variable="velocity_amplitude">
          <Real value="1.993954"/>
        </InitialValue>
        <InitialValue variable="velocity_frequency">
          <Real value="19.09859317102744"/>
        </InitialValue>
        <InitialValue variable="sigma_w">
          <Real value="0.0"/>
        </InitialValue>
        <InitialValue variable="L_w">
          <Real value="533.4"/>
        </InitialValue>
        <InitialValue variable="U">
          <Real value="498.4886"/>
        </InitialValue>
        <InitialValue variable="seed">
          <Integer value="1"/>
        </InitialValue>
        <InitialValue variable="sample_time">
          <Real value="0.001"/>
        </InitialValue>
      </InitialValues>
    </Simulator>
    <Simulator name="plate" source="DamagedCompositePlate.fmu" stepSize="0.005">
      <InitialValues>
        <InitialValue variable="gust.amplitude">
          <Real value="0.0"/>
        </InitialValue>
      </InitialValues>
    </Simulator>
  </Simulators>
  <Connections>
    <VariableConnection>
      <Variable simulator="gust" name="gust_velocity"/>
      <Variable simulator="plate" name="gust_velocity"/>
    </VariableConnection>
    <VariableConnection>
      <Variable simulator="gust" name="gust_pressure"/>
      <Variable simulator="plate" name="gust_pressure"/>
    </VariableConnection>
  </Connections>
</OspSystemStructure>
