"""The Panda as the controller sees it: published parameters, batched kinematics, IK.
"""
