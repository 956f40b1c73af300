"""revertive.sim"""
