<?xml version="1.0"?>
<!--
  zenflock_uav: a 90 kg fixed-wing UAV for zenflock's 6-DoF JSBSim plant.

  SOURCE. The Aerosonde UAV of R. W. Beard and T. W. McLain, "Small Unmanned Aircraft:
  Theory and Practice", Princeton University Press, 2012, Appendix E (Table E.2), with
  the nonlinear lift and drag of Chapter 4 (Eqs. 4.9-4.11). Every dimensionless
  stability and control derivative of Table E.2 is kept as published, except two signs
  (below); the geometry and inertias are scaled up to the paper's 90 kg.

  SCALING (geometric similarity at the same density, so the same aspect ratio):
    mass ratio      k_m = 90 / 13.5 = 6.6667
    length ratio    s   = k_m^(1/3) = 1.88207
    span            b   = 2.8956 m  * s   = 5.4497 m   (AR = b^2/S = 15.245, unchanged)
    chord           c   = 0.18994 m * s   = 0.35748 m
    wing area       S   = 0.55 m^2  * s^2 = 1.94821 m^2
    inertias        J   = J_Aerosonde * k_m * s^2 (= 23.6146, mass x length^2):
                    Jx 0.8244 -> 19.468, Jy 1.135 -> 26.803, Jz 1.759 -> 41.538,
                    Jxz 0.1204 -> 2.8432 kg m^2
  Not scaled: every dimensionless coefficient, M = 50 and alpha0 = 0.4712 rad of the lift
  blending, e = 0.9. Not used: Beard's propeller model (S_prop, k_motor): thrust is the
  external force below.

  SIGN CORRECTIONS (Table E.2 entries inconsistent with the book's own conventions and
  with the later Aerosonde data of the book's supplement, uavbook.byu.edu,
  mavsim_python parameters/aerosonde_parameters.py):
    C_L_delta_e  -0.36 -> +0.36  (a trailing-edge-down elevator, which pitches the nose
                                  down with C_m_delta_e = -0.5, raises the tail's lift;
                                  supplement +0.13)
    C_Y_delta_r  -0.17 -> +0.17  (a positive, trailing-edge-left rudder pushes the tail
                                  right: +Y, consistent with C_n_delta_r < 0 and
                                  C_ell_delta_r > 0; supplement +0.19)

  CONVENTIONS (JSBSim's, which are Beard's): body x forward, y right, z down; positive
  elevator = trailing edge down (nose-down moment), positive aileron = right roll,
  positive rudder = trailing edge left (nose-left moment), as c172p's fcs/*-cmd-norm.
  Inputs: fcs/aileron-cmd-norm, fcs/elevator-cmd-norm, fcs/rudder-cmd-norm in [-1, 1],
  fcs/throttle-cmd-norm in [0, 1].

  AERODYNAMICS (Beard Ch. 4, coefficients about the CG, AERORP = CG):
    C_L(alpha) = (1 - sigma) (C_L0 + C_La alpha) + sigma 2 sign(alpha) sin^2(alpha) cos(alpha)
                 (Eq. 4.9-4.10; tabulated below: exact on the linear part, 1 deg steps near
                 the stall; C_L max 1.63 at 24 deg)
    C_D(alpha) = C_D_p + (C_L0 + C_La alpha)^2 / (pi e AR)     (Eq. 4.11)
    lift and drag act in the wind axes (JSBSim LIFT, DRAG), the side force in SIDE;
    moments in the body axes; rate terms with b/2V (aero/bi2vel) and c/2V (aero/ci2vel).

  THRUST: an external force along body x through the CG, T = T_max x throttle lagged by
  a first-order engine lag, tau = 0.3 s (fcs/throttle-lagged-norm), T_max = 550 N.
  Why: the simplest robust choice, no engine, fuel or propeller state to trim or to
  drift, thrust independent of airspeed; T_max gives a sustained 20 deg climb at 56 m/s
  near 1100 m MSL at ~83 % throttle (drag ~152 N + W sin 20 deg ~302 N).

  CONTROL SURFACES: +-25 deg each (a zenflock choice: Table E.2 gives no limits), servo
  lag 20 1/s (tau 0.05 s), rate 300 deg/s (normalised 12 /s).

  PERFORMANCE (ISA, 1088 m MSL, rho 1.102 kg/m^3, W = 882.6 N; trims of
  sim_bridge/jsbsim_plant.py, elevator as deflection, thrust T_max x throttle):
    40 m/s level: alpha  4.46 deg, elevator -6.07 deg, throttle 0.159 ( 87 N), C_L 0.51
    56 m/s level: alpha -0.02 deg, elevator -2.66 deg, throttle 0.279 (153 N), C_L 0.26
    72 m/s level: alpha -1.86 deg, elevator -1.26 deg, throttle 0.449 (247 N), C_L 0.16
    56 m/s, 20 deg climb (steady): throttle 0.826 (454 N)
    1 g stall (C_L max 1.63 at 24 deg): 22.5 m/s. At 56 m/s a 12 deg/s heading rate needs
    50 deg of bank: n = 1.56, C_L 0.41, alpha 2.3 deg (flown), stall in that turn at 28 m/s; the
    40-72 m/s envelope keeps a factor >= 1.4 on stall speed, which ArduPlane's load-factor
    roll limit (arduplane.py) preserves at low speed.
-->
<fdm_config name="zenflock_uav" version="2.0" release="BETA"
    xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
    xsi:noNamespaceSchemaLocation="http://jsbsim.sourceforge.net/JSBSim.xsd">

    <fileheader>
        <author> zenflock </author>
        <filecreationdate> 2025-01-01 </filecreationdate>
        <version> 1.0 </version>
        <description> 90 kg fixed-wing UAV: the Aerosonde of Beard and McLain (2012,
            Appendix E) scaled up geometrically; thrust as an external force </description>
        <reference refID="BeardMcLain2012"
                   author="R. W. Beard, T. W. McLain"
                   title="Small Unmanned Aircraft: Theory and Practice, Appendix E"
                   date="2012"/>
    </fileheader>

    <metrics>
        <wingarea unit="M2"> 1.94821 </wingarea>
        <wingspan unit="M"> 5.44973 </wingspan>
        <chord unit="M"> 0.35748 </chord>
        <htailarea unit="M2"> 0 </htailarea>
        <htailarm unit="M"> 0 </htailarm>
        <vtailarea unit="M2"> 0 </vtailarea>
        <vtailarm unit="M"> 0 </vtailarm>
        <location name="AERORP" unit="M">
            <x> 0 </x>
            <y> 0 </y>
            <z> 0 </z>
        </location>
        <location name="EYEPOINT" unit="M">
            <x> -0.5 </x>
            <y> 0 </y>
            <z> 0.1 </z>
        </location>
        <location name="VRP" unit="M">
            <x> 0 </x>
            <y> 0 </y>
            <z> 0 </z>
        </location>
    </metrics>

    <!-- products of inertia entered as integral(x z dm) in body axes (Beard's J_xz > 0):
         negated_crossproduct_inertia="false", so the tensor element is -J_xz -->
    <mass_balance negated_crossproduct_inertia="false">
        <ixx unit="KG*M2"> 19.4679 </ixx>
        <iyy unit="KG*M2"> 26.8026 </iyy>
        <izz unit="KG*M2"> 41.5381 </izz>
        <ixy unit="KG*M2"> 0 </ixy>
        <ixz unit="KG*M2"> 2.84320 </ixz>
        <iyz unit="KG*M2"> 0 </iyz>
        <emptywt unit="KG"> 90.0 </emptywt>
        <location name="CG" unit="M">
            <x> 0 </x>
            <y> 0 </y>
            <z> 0 </z>
        </location>
    </mass_balance>

    <!-- air start only: one contact point so that JSBSim has a ground model -->
    <ground_reactions>
        <contact type="STRUCTURE" name="BELLY">
            <location unit="M">
                <x> 0 </x>
                <y> 0 </y>
                <z> -0.3 </z>
            </location>
            <static_friction> 0.8 </static_friction>
            <dynamic_friction> 0.5 </dynamic_friction>
            <spring_coeff unit="N/M"> 20000 </spring_coeff>
            <damping_coeff unit="N/M/SEC"> 2000 </damping_coeff>
        </contact>
    </ground_reactions>

    <external_reactions>
        <!-- T = T_max (550 N = 123.645 lbf) x lagged throttle, along body x at the CG -->
        <force name="thrust" frame="BODY">
            <function>
                <product>
                    <property> fcs/throttle-lagged-norm </property>
                    <value> 123.645 </value>
                </product>
            </function>
            <location unit="M">
                <x> 0 </x>
                <y> 0 </y>
                <z> 0 </z>
            </location>
            <direction>
                <x> 1 </x>
                <y> 0 </y>
                <z> 0 </z>
            </direction>
        </force>
    </external_reactions>

    <flight_control name="zenflock_uav">
        <property value="0"> fcs/throttle-cmd-norm </property>

        <channel name="Pitch">
            <actuator name="fcs/elevator-servo-norm">
                <input> fcs/elevator-cmd-norm </input>
                <lag> 20 </lag>
                <rate_limit> 12 </rate_limit>
                <clipto> <min> -1 </min> <max> 1 </max> </clipto>
            </actuator>
            <pure_gain name="fcs/elevator-pos-rad">
                <input> fcs/elevator-servo-norm </input>
                <gain> 0.436332 </gain>
            </pure_gain>
        </channel>

        <channel name="Roll">
            <actuator name="fcs/aileron-servo-norm">
                <input> fcs/aileron-cmd-norm </input>
                <lag> 20 </lag>
                <rate_limit> 12 </rate_limit>
                <clipto> <min> -1 </min> <max> 1 </max> </clipto>
            </actuator>
            <pure_gain name="fcs/aileron-pos-rad">
                <input> fcs/aileron-servo-norm </input>
                <gain> 0.436332 </gain>
            </pure_gain>
        </channel>

        <channel name="Yaw">
            <actuator name="fcs/rudder-servo-norm">
                <input> fcs/rudder-cmd-norm </input>
                <lag> 20 </lag>
                <rate_limit> 12 </rate_limit>
                <clipto> <min> -1 </min> <max> 1 </max> </clipto>
            </actuator>
            <pure_gain name="fcs/rudder-pos-rad">
                <input> fcs/rudder-servo-norm </input>
                <gain> 0.436332 </gain>
            </pure_gain>
        </channel>

        <channel name="Thrust">
            <!-- engine lag: first order, tau = 0.3 s (lag = 1/tau); an actuator rather than a
                 lag_filter so that it starts at its input while JSBSim's trim status is set -->
            <actuator name="fcs/throttle-lagged-norm">
                <input> fcs/throttle-cmd-norm </input>
                <lag> 3.33333 </lag>
                <clipto> <min> 0 </min> <max> 1 </max> </clipto>
            </actuator>
        </channel>
    </flight_control>

    <aerodynamics>
        <axis name="LIFT">
            <function name="aero/force/lift_alpha">
                <description> Lift of Eq. 4.9-4.10: C_L(alpha), C_L0 0.28, C_La 3.45, M 50, alpha0 0.4712 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <table>
                        <independentVar lookup="row"> aero/alpha-rad </independentVar>
                        <tableData>
                            -1.57080   0.00000
                            -1.04720  -0.75000
                            -0.78540  -0.70711
                            -0.69813  -0.63304
                            -0.61087  -0.54018
                            -0.55851  -0.49098
                            -0.52360  -0.50722
                            -0.50615  -0.56770
                            -0.48869  -0.68844
                            -0.47124  -0.85605
                            -0.45379  -1.00813
                            -0.43633  -1.09111
                            -0.41888  -1.10636
                            -0.40143  -1.08050
                            -0.38397  -1.03482
                            -0.34907  -0.92271
                             0.00000   0.28000
                             0.34907   1.48147
                             0.38397   1.58776
                             0.40143   1.62391
                             0.41888   1.62822
                             0.43633   1.56774
                             0.45379   1.40287
                             0.47124   1.13578
                             0.48869   0.85325
                             0.50615   0.65080
                             0.52360   0.54522
                             0.55851   0.49801
                             0.61087   0.54070
                             0.69813   0.63305
                             0.78540   0.70711
                             1.04720   0.75000
                             1.57080   0.00000
                        </tableData>
                    </table>
                </product>
            </function>
            <function name="aero/force/lift_elevator">
                <description> C_L_delta_e = +0.36 (sign corrected, see header) </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> fcs/elevator-pos-rad </property>
                    <value> 0.36 </value>
                </product>
            </function>
        </axis>

        <axis name="DRAG">
            <function name="aero/force/drag_alpha">
                <description> Eq. 4.11: C_D_p + (C_L0 + C_La alpha)^2 / (pi e AR), C_D_p 0.0437, e 0.9, AR 15.245 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <sum>
                        <value> 0.0437 </value>
                        <product>
                            <value> 0.0232003 </value>
                            <pow>
                                <sum>
                                    <value> 0.28 </value>
                                    <product>
                                        <value> 3.45 </value>
                                        <property> aero/alpha-rad </property>
                                    </product>
                                </sum>
                                <value> 2 </value>
                            </pow>
                        </product>
                    </sum>
                </product>
            </function>
        </axis>

        <axis name="SIDE">
            <function name="aero/force/side_beta">
                <description> C_Y_beta = -0.98 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> aero/beta-rad </property>
                    <value> -0.98 </value>
                </product>
            </function>
            <function name="aero/force/side_rudder">
                <description> C_Y_delta_r = +0.17 (sign corrected, see header) </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> fcs/rudder-pos-rad </property>
                    <value> 0.17 </value>
                </product>
            </function>
        </axis>

        <axis name="ROLL">
            <function name="aero/moment/roll_beta">
                <description> C_ell_beta = -0.12 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/beta-rad </property>
                    <value> -0.12 </value>
                </product>
            </function>
            <function name="aero/moment/roll_p">
                <description> C_ell_p = -0.26 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/bi2vel </property>
                    <property> velocities/p-aero-rad_sec </property>
                    <value> -0.26 </value>
                </product>
            </function>
            <function name="aero/moment/roll_r">
                <description> C_ell_r = 0.14 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/bi2vel </property>
                    <property> velocities/r-aero-rad_sec </property>
                    <value> 0.14 </value>
                </product>
            </function>
            <function name="aero/moment/roll_aileron">
                <description> C_ell_delta_a = 0.08 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> fcs/aileron-pos-rad </property>
                    <value> 0.08 </value>
                </product>
            </function>
            <function name="aero/moment/roll_rudder">
                <description> C_ell_delta_r = 0.105 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> fcs/rudder-pos-rad </property>
                    <value> 0.105 </value>
                </product>
            </function>
        </axis>

        <axis name="PITCH">
            <function name="aero/moment/pitch_basic">
                <description> C_m0 + C_m_alpha alpha = -0.02338 - 0.38 alpha </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/cbarw-ft </property>
                    <sum>
                        <value> -0.02338 </value>
                        <product>
                            <value> -0.38 </value>
                            <property> aero/alpha-rad </property>
                        </product>
                    </sum>
                </product>
            </function>
            <function name="aero/moment/pitch_q">
                <description> C_m_q = -3.6 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/cbarw-ft </property>
                    <property> aero/ci2vel </property>
                    <property> velocities/q-aero-rad_sec </property>
                    <value> -3.6 </value>
                </product>
            </function>
            <function name="aero/moment/pitch_elevator">
                <description> C_m_delta_e = -0.5 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/cbarw-ft </property>
                    <property> fcs/elevator-pos-rad </property>
                    <value> -0.5 </value>
                </product>
            </function>
        </axis>

        <axis name="YAW">
            <function name="aero/moment/yaw_beta">
                <description> C_n_beta = 0.25 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/beta-rad </property>
                    <value> 0.25 </value>
                </product>
            </function>
            <function name="aero/moment/yaw_p">
                <description> C_n_p = 0.022 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/bi2vel </property>
                    <property> velocities/p-aero-rad_sec </property>
                    <value> 0.022 </value>
                </product>
            </function>
            <function name="aero/moment/yaw_r">
                <description> C_n_r = -0.35 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> aero/bi2vel </property>
                    <property> velocities/r-aero-rad_sec </property>
                    <value> -0.35 </value>
                </product>
            </function>
            <function name="aero/moment/yaw_aileron">
                <description> C_n_delta_a = 0.06 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> fcs/aileron-pos-rad </property>
                    <value> 0.06 </value>
                </product>
            </function>
            <function name="aero/moment/yaw_rudder">
                <description> C_n_delta_r = -0.032 </description>
                <product>
                    <property> aero/qbar-psf </property>
                    <property> metrics/Sw-sqft </property>
                    <property> metrics/bw-ft </property>
                    <property> fcs/rudder-pos-rad </property>
                    <value> -0.032 </value>
                </product>
            </function>
        </axis>
    </aerodynamics>
</fdm_config>
