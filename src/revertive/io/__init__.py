"""revertive.io"""
