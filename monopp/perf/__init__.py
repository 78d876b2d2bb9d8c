"""Performance measurements behind ``python -m monopp.benchmark``.

``inference`` times the student's inference paths against the Monodepth2-style float32
forward and checks each path's depth against plain float32; ``training`` times MonoPP's
stage-1 and stage-3 steps against a Monodepth2-style step; ``loader`` measures the KITTI-layout
loader; ``flops`` counts FLOPs, measures the machine's GEMM peak and turns both into efficiency
and overhead figures; ``report`` turns the results into the table, markdown and JSON.
"""
