"""agrihil.perception"""
