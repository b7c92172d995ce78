"""agrihil.control"""
