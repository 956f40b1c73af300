"""revertive.skills"""
