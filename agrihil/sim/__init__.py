"""agrihil.sim"""
