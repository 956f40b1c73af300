"""revertive.experiments"""
