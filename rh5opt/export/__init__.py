"""Files for use outside rh5opt: the case's self-contained C solver (:mod:`.c_solver`,
``rh5opt export-c``), the case's MPC as a C library (:mod:`.c_mpc`, ``rh5opt export-c
--mpc``; its fixed C sources: :mod:`.mpc_sources`) and ROS 2 bags of a result folder
(:mod:`.ros2`, ``rh5opt export ros2``). The 1 kHz trajectory file and the plan on every joint
are :mod:`rh5opt.results.trajectory` and :mod:`rh5opt.results.whole_robot`; atomic writing
is :mod:`rh5opt.util.atomic`."""
